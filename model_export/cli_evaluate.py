"""``vpigeon evaluate``: the paper's evaluation of a trained model, or of a runtime bundle.

Examples::

    vpigeon evaluate --model build/model --data test.npz --out build/eval
    vpigeon evaluate --bundle controller/default_bundle --data test.npz --out build/eval-bundle

With ``--model`` it writes ``report.json`` (schema: docs/report-schema.md),
``report.md``, ``realism_hist.png``, ``fig3_headbob.png``, ``fig5_nstep.png``
and ``fig5_nstep.json`` into --out; the baselines are read from
``MODEL/baselines`` (trained by ``vpigeon train`` on the model's own training
data). With ``--bundle`` it measures the bundle through the rig's
``RuntimeModel``: realism and 1-step fill-in through ``fillin.onnx`` beside
the copy-last-frame baseline (``report.json``, ``report.md``,
``realism_hist.png``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from model_export.cli_options import add_bvh_options, check_out_dir
from model_export.evaluate import EvalSettings
from vpigeon.errors import DataFormatError

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vpigeon evaluate", description=__doc__.split("\n\n")[0])
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--model", type=Path, help="model directory from `vpigeon train`")
    what.add_argument("--bundle", type=Path, help="runtime bundle directory from `vpigeon export`")
    p.add_argument("--data", required=True, help="test file: .npz container, .bvh, .c3d")
    p.add_argument("--out", required=True, type=Path, help="report directory to write (created)")
    p.add_argument("--segments", help="BVH map body=J,head=J,left_foot=J,right_foot=J")
    p.add_argument("--markers", help="C3D marker map")
    add_bvh_options(p)
    p.add_argument("--fps", type=float, help="resample the test data to this frame rate "
                   "(default: keep it, with a warning if it differs from the model's)")
    p.add_argument("--seeds", type=int, default=8, help="generations for the realism metrics (8)")
    p.add_argument("--seconds", type=float, default=60.0, help="seconds per generation (60)")
    p.add_argument("--trials", type=int, default=25, help="trials of stochastic models (25)")
    p.add_argument("--horizon", type=int, default=30, help="N-step horizon in frames (30)")
    p.add_argument("--nstep-starts", type=int, default=100, help="start frames of N-step runs (100)")
    p.add_argument("--nstep-trials", type=int, default=5, help="trials per stochastic N-step curve (5)")
    p.add_argument("--max-frames", type=int, help="evaluate 1-step fill-in on this many evenly "
                   "spaced frames (default: all)")
    p.add_argument("--gen-frames", type=int, help="frames of generated motion for Table 1 "
                   "(default: the longest test sequence)")
    p.add_argument("--blend", type=float, default=0.5,
                   help="top-down weight alpha of the 2-layer fill-in blend (0.5)")
    p.add_argument("--gibbs", type=int, default=30, help="Gibbs iterations per frame (30)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress messages or bars")
    return p


def _trained_fps(args) -> float:
    """The frame rate the model or bundle was trained at."""
    if args.bundle is not None:
        from controller.bundle import load_bundle
        return load_bundle(args.bundle).fps
    from model_export.params import load_model
    return float(load_model(args.model).meta.get("fps", 120.0))


def load_test_data(args, trained_fps: float):
    """The test data, resampled with --fps; warns if its rate differs from the model's."""
    from model_export.io import load_any

    data = load_any(args.data, segments=args.segments, markers=args.markers, fps=args.fps,
                    bvh_units=args.bvh_units, bvh_up=args.bvh_up)
    if abs(float(data.fps) - trained_fps) > 1e-6 * trained_fps:
        log.warning("warning: %s is at %g fps, the model was trained at %g fps; its dynamics are "
                    "per frame, so the figures are not comparable (pass --fps %g to resample)",
                    args.data, data.fps, trained_fps, trained_fps)
    return data


def _settings(args) -> EvalSettings:
    for name in ("seeds", "trials", "gibbs"):
        if getattr(args, name) < 1:
            raise DataFormatError(f"--{name} must be at least 1, got {getattr(args, name)}",
                                  hint=f"pass --{name} 1 or more")
    if not args.seconds > 0:
        raise DataFormatError(f"--seconds must be positive, got {args.seconds}",
                              hint="pass e.g. --seconds 60")
    return EvalSettings(trials=args.trials, horizon=args.horizon, nstep_starts=args.nstep_starts,
                        nstep_trials=args.nstep_trials, max_frames=args.max_frames,
                        gen_frames=args.gen_frames, blend=args.blend, gibbs=args.gibbs,
                        seed=args.seed, seeds=args.seeds, seconds=args.seconds,
                        progress=not args.quiet)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv[1:])
    check_out_dir(args.out, "--out")
    settings = _settings(args)
    data = load_test_data(args, _trained_fps(args))
    t0 = time.monotonic()
    say = None if args.quiet else (
        lambda text: print(f"[{time.monotonic() - t0:7.1f} s] {text}", file=sys.stderr))
    if args.bundle is not None:
        from model_export.eval_bundle import evaluate_bundle
        report, figures = evaluate_bundle(args.bundle, data, settings, say)
        source = {"bundle": str(args.bundle)}
    else:
        from model_export.evaluate import evaluate
        report, figures = evaluate(args.model, data, settings, say)
        source = {"model": str(args.model)}
    from model_export.report import write_report
    report = {"format": "vpigeon-report", "version": 2, **source, "data": str(args.data),
              "data_fps": float(data.fps),
              "settings": {k: v for k, v in vars(settings).items() if k != "progress"},
              "command": " ".join(["vpigeon", *argv]), **report}
    write_report(args.out, report, figures)
    print(f"report written to {args.out}/report.md")
    return 0
