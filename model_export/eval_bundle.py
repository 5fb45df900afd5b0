"""``vpigeon evaluate --bundle DIR``: measure what the rig shows.

The bundle runs through :class:`controller.runtime_model.RuntimeModel`, the
class the rig loop uses, with its default precision (``generate_int8.onnx``
when the bundle has it):

- realism (:mod:`model_export.realism`): ``seeds`` generations of
  ``seconds`` each, ``reset(seed)`` from the bundle's seed history then
  ``step_generate`` frame by frame, against the test data;
- 1-step fill-in of the right foot through ``fillin.onnx``
  (``reset(0, history)`` with the N true past frames, then ``step_fillin``),
  beside the copy-last-frame baseline ``last``.
"""

from __future__ import annotations

import numpy as np
from tqdm.auto import tqdm

from controller.runtime_model import RuntimeModel
from model_export.evaluate import (RIGHT_FOOT, RIGHT_FOOT_POS, EvalSettings, _subsample, beats,
                                   body_head_runs, eval_points)
from model_export.fit import complete_runs
from model_export.realism import realism


def bundle_runs(rt: RuntimeModel, settings: EvalSettings) -> list:
    """One un-normalised generation (T, 24) float64 per seed ``0 .. seeds - 1``."""
    n = int(round(settings.seconds * rt.fps))
    runs = []
    bar = tqdm(total=n * settings.seeds, desc="generate (bundle)", unit="frame",
               disable=not settings.progress, dynamic_ncols=True, mininterval=1.0)
    for seed in range(settings.seeds):
        rt.reset(settings.seed + seed)
        out = np.zeros((n, 24), np.float32)
        for t in range(n):
            rt.step_generate(out[t])
        bar.update(n)
        runs.append(out.astype(np.float64))
    bar.close()
    return runs


def bundle_one_step(rt: RuntimeModel, data, settings: EvalSettings) -> tuple[dict, int]:
    """Right-foot 1-step error (mm) of ``fillin.onnx`` and of copying the last frame."""
    N = rt.order
    runs = [data.frames[a:b] for a, b in complete_runs(data.mask, data.sequence_starts)]
    points = _subsample(eval_points(runs, N), settings.max_frames)
    known = np.ones(24, bool)
    known[RIGHT_FOOT] = False
    out = np.zeros(24, np.float32)
    errors = {"fillin_onnx": [], "last": []}
    for i, t in tqdm(points, desc="1-step fill-in (bundle)", unit="frame",
                     disable=not settings.progress, dynamic_ncols=True, mininterval=1.0):
        frames = runs[i]
        rt.reset(0, frames[t - N:t][::-1])
        rt.step_fillin(np.where(known, frames[t], np.nan), known, out)
        truth = frames[t, RIGHT_FOOT_POS]
        errors["fillin_onnx"].append(np.linalg.norm(out[RIGHT_FOOT_POS] - truth))
        errors["last"].append(np.linalg.norm(frames[t - 1, RIGHT_FOOT_POS] - truth))
    one = {k: {"mean": float(np.mean(v)), "std": 0.0, "trials": 1} for k, v in errors.items()}
    return one, len(points)


def evaluate_bundle(bundle_dir, data, settings: EvalSettings, progress=None) -> tuple[dict, dict]:
    """Realism and 1-step fill-in of a bundle; returns (report dict, figure data dict).

    Raises
    ------
    BundleError
        If the bundle is incomplete, corrupt, or its graphs do not fit its dims
        (from :func:`controller.bundle.load_bundle` and the graph checks).
    """
    say = progress or (lambda text: None)
    rt = RuntimeModel.load(bundle_dir)
    say(f"1-step fill-in through fillin.onnx ({rt.precision} generation graph)")
    one, n_points = bundle_one_step(rt, data, settings)
    say(f"realism: {settings.seeds} seeds x {settings.seconds:g} s through RuntimeModel")
    section, samples = realism(body_head_runs(data), bundle_runs(rt, settings), float(data.fps))
    report = {"precision": rt.precision, "realism": section,
              "fill_in": {"one_step_mm": one, "beats_last": beats(one),
                          "one_step_frames": n_points, "missing": "right_foot (columns 18-23)"},
              "training_data_sha256": rt.bundle.manifest.get("training_data_sha256")}
    return report, {"realism": samples, "fps": float(data.fps)}
