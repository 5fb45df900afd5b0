"""The recipe of the bundled default model (``make bundle``; docs/bundle.md).

From a clean checkout::

    make bundle            # = OPENBLAS_NUM_THREADS=1 nice -n 10 .venv/bin/python -m model_export.recipe

1. makes the training data with the synthetic pigeon and checks its sha256
   (:func:`model_export.fit.data_hash`) against :data:`TRAINING_DATA_SHA256`
   (a different hash means the generator changed: the bundle would not be
   the one committed; stop unless ``--new-data``);
2. trains with :data:`TRAIN_ARGS` (``vpigeon train``; the command, the data
   source and the code commit go into model.json and bundle.json);
3. exports with the int8 graph into ``controller/default_bundle`` (or ``--out``);
4. evaluates the bundle on held-out synthetic test data (another seed) with
   ``vpigeon evaluate --bundle`` (8 seeds x 60 s) into ``build/bundle/eval``.

``python -m model_export.recipe --check-data`` does step 1 only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vpigeon.errors import ModelError

#: the synthetic training and test data: (frames, seed)
TRAIN_DATA = (14400, 1)
TEST_DATA = (57600, 2)
#: sha256 of the training container's frames, mask and sequence starts (fit.data_hash)
TRAINING_DATA_SHA256 = "76c1197149ecd6c5aafb884cce586137d556b2e603d4d4a35a94c92aa359a1d3"
#: the training options of the default bundle (docs/results.md says why each)
TRAIN_ARGS = ["--layers", "2", "--hidden", "600", "--order", "12", "--epochs", "100",
              "--epochs2", "60", "--cd", "10", "--seed", "0", "--no-baselines", "--no-progress"]


def make_data(work: Path) -> tuple[Path, Path, str]:
    """Write the training and test containers; returns their paths and the training hash."""
    from model_export.container import load
    from model_export.fit import data_hash
    from vpigeon import cli

    work.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, (frames, seed) in (("train", TRAIN_DATA), ("test", TEST_DATA)):
        path = work / f"{name}.npz"
        if cli.main(["synth", "--frames", str(frames), "--seed", str(seed), "--out", str(path)]) != 0:
            raise ModelError(f"recipe: `vpigeon synth` failed for {path}")
        paths.append(path)
    return paths[0], paths[1], data_hash([load(paths[0])])


def training_data_sha256() -> str:
    """The hash of the recipe's training data, made in memory (a few seconds)."""
    from model_export.fit import data_hash
    from model_export.synth import synthesize

    frames, seed = TRAIN_DATA
    return data_hash([synthesize(frames, seed).data])


def check_hash(digest: str, new_data: bool) -> None:
    if TRAINING_DATA_SHA256 is None or digest == TRAINING_DATA_SHA256 or new_data:
        return
    raise ModelError(f"recipe: the training data's sha256 is {digest}, the recipe expects "
                     f"{TRAINING_DATA_SHA256}: the synthetic pigeon (code or synth_params.toml) "
                     "changed since the default bundle was made",
                     hint="restore the generator, or rebuild with --new-data and commit the new "
                          "hash into model_export/recipe.py")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m model_export.recipe", description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("build/bundle"),
                    help="scratch folder (default build/bundle; paths are recorded as given)")
    ap.add_argument("--out", type=Path, default=Path("controller/default_bundle"))
    ap.add_argument("--check-data", action="store_true", help="only make the data and check its hash")
    ap.add_argument("--new-data", action="store_true", help="accept a training-data hash that differs")
    args = ap.parse_args(argv)
    from vpigeon import cli

    train, test, digest = make_data(args.work)
    print(f"training data sha256 {digest}")
    check_hash(digest, args.new_data)
    if args.check_data:
        return 0
    model = args.work / "model"
    steps = [["train", "--data", str(train), "--out", str(model), *TRAIN_ARGS],
             ["export", "--model", str(model), "--out", str(args.out), "--int8"],
             ["bundle", "check", str(args.out)],
             ["evaluate", "--bundle", str(args.out), "--data", str(test),
              "--out", str(args.work / "eval")]]
    for step in steps:
        print("+ vpigeon " + " ".join(step), flush=True)
        code = cli.main(step)
        if code != 0:
            return code
    return 0


if __name__ == "__main__":
    sys.exit(main())
