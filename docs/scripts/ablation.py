"""One training choice, measured: train, export, evaluate the bundle, summarise (docs/results.md).

    .venv/bin/python docs/scripts/ablation.py NAME TRAIN.npz TEST.npz [--seconds S]
        [--final mean|sample] [--model-of OTHER] -- TRAIN-ARGS...

A finished model in build/ablation/NAME/model (or OTHER's, with --model-of)
is reused: only export (with --final) and evaluation rerun.

Runs ``vpigeon train --data TRAIN --out build/ablation/NAME --no-baselines
TRAIN-ARGS``, ``vpigeon export`` (with the int8 graph for 2 layers, as the
default bundle), ``vpigeon evaluate --bundle`` (8 seeds x S s, 1-step
fill-in on 1,000 test frames), and prints one JSON line with the figures
docs/results.md tabulates, also written to ``build/ablation/NAME/summary.json``.
It adds each layer's correlation of the trained A and W with their initial
values (recomputed from the training seed), which shows whether they learned.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from model_export.fit import _seeds
from model_export.params import init_params, load_model
from vpigeon import cli


def init_correlations(model_dir: Path) -> list[dict]:
    """Per layer: corr(trained, initial) of A, B and W, and the std of W."""
    model = load_model(model_dir)
    meta = model.meta
    layers = [model.layer1] + ([model.layer2] if model.layer2 is not None else [])
    out = []
    for layer, hp, seed in zip(layers, meta["hyperparameters"], _seeds(meta["seed"], len(layers))):
        rng = np.random.Generator(np.random.PCG64(seed))
        init = init_params(layer.n_visible, layer.n_hidden, layer.order, rng, layer.visible,
                           hp["init_scale"], hp.get("hidden_bias_init", 0.0))
        row = {k: float(np.corrcoef(getattr(layer, k).ravel(), getattr(init, k).ravel())[0, 1])
               for k in ("A", "B", "W")}
        row["W_std"] = float(layer.W.std())
        out.append(row)
    return out


def main(argv: list[str]) -> int:
    split = argv.index("--")
    name, train, test, *rest = argv[:split]
    seconds = rest[rest.index("--seconds") + 1] if "--seconds" in rest else "60"
    final = ["--final", rest[rest.index("--final") + 1]] if "--final" in rest else []
    model_name = rest[rest.index("--model-of") + 1] if "--model-of" in rest else name
    train_args = argv[split + 1:]
    root = Path("build/ablation") / name
    model_dir = Path("build/ablation") / model_name / "model"
    t0 = time.process_time()
    if not (model_dir / "model.json").is_file():      # a finished model is reused
        assert cli.main(["train", "--data", train, "--out", str(model_dir), "--no-baselines",
                         "--no-progress", *train_args]) == 0
    cpu_train = time.process_time() - t0
    layers = load_model(model_dir).n_layers
    assert cli.main(["export", "--model", str(model_dir), "--out", str(root / "bundle"),
                     "--quiet", *final, *(["--int8"] if layers == 2 else [])]) == 0
    assert cli.main(["evaluate", "--bundle", str(root / "bundle"), "--data", test, "--out",
                     str(root / "eval"), "--seconds", seconds, "--max-frames", "1000",
                     "--quiet"]) == 0
    report = json.loads((root / "eval" / "report.json").read_text())
    r, one = report["realism"], report["fill_in"]["one_step_mm"]
    summary = {"name": name, "train_args": train_args, "cpu_train_s": round(cpu_train, 1),
               "final": final[1] if final else "model's", "model": str(model_dir),
               "init_corr": init_correlations(model_dir),
               "fillin_mm": one["fillin_onnx"]["mean"], "last_mm": one["last"]["mean"],
               **{k: r[k] for k in ("turn_rate_ks", "speed_ks", "seed_corr_max", "circling",
                                    "hold_path_std_ratio", "bob_freq_ks", "hold_s_ks",
                                    "thrust_s_ks", "duty_factor_ks", "lr_phase_ks")},
               "turn_rate_median": r["turn_rate_median_deg_s"], "speed_median": r["speed_median_mm_s"],
               "mean_turn_rate_deg_s": [round(x, 1) for x in r["mean_turn_rate_deg_s"]],
               "seed_corr": r["seed_corr"]}
    (root / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
