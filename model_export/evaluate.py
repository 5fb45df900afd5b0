"""The paper's evaluation: head-bob (Table 1), 1-step fill-in (Table 2), N-step (Fig. 5).

The test data are normalised with the model's mean/std; only fully observed
frames with a full history take part. The missing dims are the right foot's
6 dof (columns 18-23); the error is the Euclidean distance in mm of the right
foot's position (columns 18-20, relative to the body, which is known, so
equal to the world error) after un-normalising.

Models compared (keys in report.json, see docs/report-schema.md): ``last``
(copy the previous frame), ``nn``, ``ar``, ``rbm1``, ``rbm2``, ``crbm1_fe``,
``crbm1_gibbs``, ``crbm2_gibbs``. The baselines come from ``MODEL/baselines``
(trained by ``vpigeon train`` on the model's training data). The realism
section (:mod:`model_export.realism`) compares ``seeds`` generations of
``seconds`` each with the test data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from tqdm.auto import tqdm

from model_export import headbob
from model_export.fillin import (ARFill, FreeEnergyFill, GibbsFill1, GibbsFill2, LastFill, NNFill)
from model_export.fit import complete_runs, load_baselines
from model_export.inference import generate, generate_batch
from model_export.params import load_model
from model_export.realism import realism
from vpigeon.errors import DataFormatError

RIGHT_FOOT = slice(18, 24)
RIGHT_FOOT_POS = slice(18, 21)
MODEL_LABELS = {"last": "Copy last frame", "nn": "Nearest neighbour", "ar": "AR(N)", "rbm1": "1-L RBM", "rbm2": "2-L RBM",
                "crbm1_fe": "1-L CRBM (FE)", "crbm1_gibbs": "1-L CRBM (Gibbs)",
                "crbm2_gibbs": "2-L CRBM (Gibbs, blended)",
                "fillin_onnx": "1-L CRBM (FE, fillin.onnx through RuntimeModel)"}


@dataclass
class EvalSettings:
    """Options of an evaluation run (all recorded in report.json)."""

    trials: int = 25
    horizon: int = 30
    nstep_starts: int = 100
    nstep_trials: int = 5
    max_frames: int | None = None
    gen_frames: int | None = None
    blend: float = 0.5
    gibbs: int = 30
    seed: int = 0
    seeds: int = 8
    seconds: float = 60.0
    progress: bool = False
    extra: dict = field(default_factory=dict)


def fill_methods(model, baselines, settings: EvalSettings) -> list:
    """Every fill-in method of Table 2 in the paper's order, after the copy-last baseline."""
    methods = [LastFill(), NNFill(baselines.nn), ARFill(baselines.ar),
               GibbsFill1(baselines.rbm.layer1, "rbm1", settings.gibbs)]
    if baselines.rbm.layer2 is not None:
        methods.append(GibbsFill2(baselines.rbm, "rbm2", settings.blend, settings.gibbs))
    methods += [FreeEnergyFill(model.layer1, "crbm1_fe"),
                GibbsFill1(model.layer1, "crbm1_gibbs", settings.gibbs)]
    if model.layer2 is not None:
        methods.append(GibbsFill2(model, "crbm2_gibbs", settings.blend, settings.gibbs))
    return methods


def test_sequences(data, model) -> list:
    """Normalised complete runs of the test data, list of (T_s, V)."""
    norm = model.normalise(data.frames)
    return [norm[a:b] for a, b in complete_runs(data.mask, data.sequence_starts)]


def eval_points(sequences: list, history: int, tail: int = 1) -> list:
    """(sequence, t) for every frame with ``history`` past and ``tail - 1`` future frames.

    Raises
    ------
    DataFormatError
        If no run of the test data is long enough, saying how many frames it needs.
    """
    points = [(i, t) for i, s in enumerate(sequences) for t in range(history, len(s) - tail + 1)]
    if not points:
        longest = max((len(s) for s in sequences), default=0)
        raise DataFormatError(
            f"test data too short: the evaluation needs a fully observed run of at least "
            f"{history + tail} frames ({history} of history for the model's order, {tail} to "
            f"predict); the longest run has {longest}",
            hint="use a longer test file, or lower --horizon")
    return points


def _subsample(points: list, n: int | None) -> list:
    if n is None or len(points) <= n:
        return points
    return [points[i] for i in np.linspace(0, len(points) - 1, n).round().astype(int)]


def foot_error_mm(model, v_norm: np.ndarray, truth_norm: np.ndarray) -> np.ndarray:
    """Right-foot position error (B,) in mm of normalised frames (B, V)."""
    diff = (v_norm - truth_norm)[:, RIGHT_FOOT_POS] * model.norm_std[RIGHT_FOOT_POS]
    return np.linalg.norm(diff, axis=1)


def _windows(sequences, points, history, offset=0):
    return np.stack([sequences[i][t + offset - history:t + offset] for i, t in points]) \
        if history else np.zeros((len(points), 0, sequences[0].shape[1]))


def one_step(model, methods, sequences, points, settings, rng) -> dict:
    """Table 2: mean right-foot error per method; mean/std over trials if stochastic."""
    known = np.ones(model.layer1.n_visible, bool)
    known[RIGHT_FOOT] = False
    truth = np.stack([sequences[i][t] for i, t in points])
    partial = np.where(known, truth, 0.0)
    results = {}
    for m in tqdm(methods, desc="1-step fill-in", unit="model", disable=not settings.progress,
                  dynamic_ncols=True):
        context = m.prepare(_windows(sequences, points, m.history))
        trials = settings.trials if m.stochastic else 1
        errs = [foot_error_mm(model, m.fill(context, partial, known, rng), truth).mean()
                for _ in range(trials)]
        results[m.name] = {"mean": float(np.mean(errs)), "std": float(np.std(errs)),
                           "trials": trials}
    return results


def n_step(model, method, sequences, points, horizon, trials, rng) -> list:
    """Fig. 5: mean error at steps 1..horizon, predictions fed back into the history."""
    known = np.ones(model.layer1.n_visible, bool)
    known[RIGHT_FOOT] = False
    hist = max(method.history, 1)
    total = np.zeros(horizon)
    for _ in range(trials if method.stochastic else 1):
        window = _windows(sequences, points, hist).copy()
        for n in range(horizon):
            truth = np.stack([sequences[i][t + n] for i, t in points])
            v = method.fill(method.prepare(window[:, -method.history:] if method.history
                                           else window[:, :0]), np.where(known, truth, 0.0),
                            known, rng)
            total[n] += foot_error_mm(model, v, truth).mean()
            window[:, :-1] = window[:, 1:]
            window[:, -1] = v
    return (total / (trials if method.stochastic else 1)).tolist()


def body_head_runs(data) -> list:
    """Un-normalised runs (T_s, 24) whose body and head (cols 0-11) are observed.

    Head-bob and realism need body and head only: occluded feet (gap-filled
    in the container) do not cut the runs.
    """
    return [data.frames[a:b] for a, b in complete_runs(data.mask[:, :12], data.sequence_starts)]


def beats(one_step_mm: dict, baseline: str = "last") -> list:
    """Names of the methods whose mean 1-step error is below ``baseline``'s."""
    ref = one_step_mm[baseline]["mean"]
    return [k for k, v in one_step_mm.items() if k != baseline and v["mean"] < ref]


def generated_runs(model, settings: EvalSettings, rng) -> list:
    """``settings.seeds`` generations of ``settings.seconds`` (un-normalised, float32 arithmetic)."""
    n = int(round(settings.seconds * float(model.meta.get("fps", 120.0))))
    fast = type(model)(model.layer1.astype(np.float32),
                       None if model.layer2 is None else model.layer2.astype(np.float32),
                       model.norm_mean, model.norm_std, model.seed_history, model.meta)
    runs = generate_batch(fast, n, settings.seeds, rng, settings.gibbs, progress=settings.progress)
    return [model.denormalise(r.astype(np.float64)) for r in runs]


def head_bob_section(model, baselines, data, sequences, settings, rng) -> tuple[dict, dict]:
    """Table 1 figures for the data, the model's generated motion and AR generated motion."""
    fps = float(data.fps)
    raw = body_head_runs(data)
    n_gen = settings.gen_frames or max(len(s) for s in raw)
    gen_name = "crbm2" if model.layer2 is not None else "crbm1"
    motions = {"data": raw,
               gen_name: [model.denormalise(generate(model, n_gen, rng, gibbs=settings.gibbs))],
               "ar": [model.denormalise(baselines.ar.generate(
                   n_gen, model.seed_history[-baselines.ar.order:], rng))]}
    analyses = {name: headbob.analyse(seqs, fps) for name, seqs in motions.items()}
    return analyses, motions


def detection_scores(data, analysis) -> dict | None:
    """Precision/recall of detected hold vs ``data.phase`` (None without ground truth)."""
    if data.phase is None:
        return None
    truth = [data.phase[a:b] for a, b in complete_runs(data.mask[:, :12], data.sequence_starts)]
    scores = {}
    for signal in headbob.SIGNALS:
        det = np.concatenate([lab[signal] for lab in analysis.labels])
        scores[signal] = headbob.precision_recall(det, np.concatenate(truth))
    return scores


def evaluate(model_dir, data, settings: EvalSettings, progress=None) -> tuple[dict, dict]:
    """Run the whole evaluation; returns (report dict, figure data dict)."""
    rng = np.random.Generator(np.random.PCG64(settings.seed))
    model, baselines = load_model(model_dir), load_baselines(model_dir)
    sequences = test_sequences(data, model)
    methods = fill_methods(model, baselines, settings)
    history = max(max(m.history for m in methods), 1)
    say = progress or (lambda text: None)
    points = _subsample(eval_points(sequences, history), settings.max_frames)
    starts = _subsample(eval_points(sequences, history, settings.horizon), settings.nstep_starts)
    say("head-bob")
    analyses, motions = head_bob_section(model, baselines, data, sequences, settings, rng)
    say(f"1-step fill-in on {len(points)} frames")
    one = one_step(model, methods, sequences, points, settings, rng)
    nstep = {}
    for m in tqdm(methods, desc="N-step", unit="model", disable=not settings.progress,
                  dynamic_ncols=True):
        nstep[m.name] = n_step(model, m, sequences, starts, settings.horizon,
                               settings.nstep_trials, rng)
    say(f"realism: {settings.seeds} seeds x {settings.seconds:g} s")
    section, samples = realism(body_head_runs(data), generated_runs(model, settings, rng),
                               float(data.fps))
    report = {
        "head_bob": {k: a.table() for k, a in analyses.items()},
        "head_bob_counts": {k: a.counts() for k, a in analyses.items()},
        "head_bob_detection": detection_scores(data, analyses["data"]),
        "fill_in": {"one_step_mm": one, "n_step_mm": nstep, "beats_last": beats(one),
                    "horizon_frames": list(range(1, settings.horizon + 1)),
                    "one_step_frames": len(points), "n_step_starts": len(starts),
                    "missing": "right_foot (columns 18-23)"},
        "realism": section,
    }
    figures = {"analyses": analyses, "fps": float(data.fps), "realism": samples}
    return report, figures
