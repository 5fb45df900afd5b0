"""``vpigeon evaluate``: the paper's evaluation of a trained model on test data.

Example::

    vpigeon evaluate --model build/model --data test.npz --out build/eval

Writes ``report.json`` (schema: docs/report-schema.md), ``report.md``,
``fig3_headbob.png``, ``fig5_nstep.png`` and ``fig5_nstep.json`` into --out.
The baselines are read from ``MODEL/baselines`` (trained by ``vpigeon train``
on the model's own training data).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from model_export.evaluate import EvalSettings, evaluate
from model_export.report import write_report


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vpigeon evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, type=Path, help="model directory from `vpigeon train`")
    p.add_argument("--data", required=True, help="test file: .npz container, .bvh, .c3d")
    p.add_argument("--out", required=True, type=Path, help="report directory to write")
    p.add_argument("--segments", help="BVH map body=J,head=J,left_foot=J,right_foot=J")
    p.add_argument("--markers", help="C3D marker map")
    p.add_argument("--fps", type=float, help="resample the test data to this frame rate")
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
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv[1:])
    from model_export.io import load_any

    data = load_any(args.data, segments=args.segments, markers=args.markers, fps=args.fps)
    settings = EvalSettings(trials=args.trials, horizon=args.horizon,
                            nstep_starts=args.nstep_starts, nstep_trials=args.nstep_trials,
                            max_frames=args.max_frames, gen_frames=args.gen_frames,
                            blend=args.blend, gibbs=args.gibbs, seed=args.seed)
    t0 = time.monotonic()
    say = None if args.quiet else (
        lambda text: print(f"[{time.monotonic() - t0:7.1f} s] {text}", file=sys.stderr))
    report, figures = evaluate(args.model, data, settings, say)
    report = {"format": "vpigeon-report", "version": 1, "model": str(args.model),
              "data": str(args.data), "settings": {k: v for k, v in vars(settings).items()},
              "command": " ".join(["vpigeon", *argv]), **report}
    report = write_report(args.out, report, figures)
    print(f"report written to {args.out}/report.md")
    return 0
