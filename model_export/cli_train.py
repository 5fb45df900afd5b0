"""``vpigeon train``: train a 1- or 2-layer CRBM (and the baselines) on mocap files.

Example::

    vpigeon train --data train.npz --out build/model --layers 2 --epochs 100

Writes ``DIR/model.npz`` + ``DIR/model.json`` (docs/ARCHITECTURE.md, "Model
files"), a checkpoint per layer (``DIR/checkpoint-layer1.npz``, ...), and the
baselines under ``DIR/baselines/`` (see :mod:`model_export.fit`). Ctrl-C saves
a checkpoint; ``--resume`` continues from it.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from model_export.cli_options import add_bvh_options, check_out_dir
from model_export.fit import (build_model, code_commit, layer_configs, prepare_training_data,
                              train_baselines, train_stack)
from model_export.params import save_model
from model_export.training import TrainConfig, TrainingInterrupted
from vpigeon.errors import ModelError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vpigeon train", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", nargs="+", required=True, metavar="FILE",
                   help="training files: .npz container, .bvh (with --segments), .c3d (with --markers)")
    p.add_argument("--out", required=True, type=Path, help="model directory to write (created)")
    p.add_argument("--layers", type=int, choices=(1, 2), default=2)
    p.add_argument("--hidden", type=int, default=600, help="hidden units of layer 1 (600)")
    p.add_argument("--hidden2", type=int, help="hidden units of layer 2 (default: --hidden)")
    p.add_argument("--order", type=int, default=12, help="past frames N (12)")
    p.add_argument("--order2", type=int, help="past frames of layer 2 (default: --order)")
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--epochs2", type=int, help="epochs of layer 2 (default: --epochs)")
    p.add_argument("--cd", type=int, default=10, help="CD-k steps (10)")
    p.add_argument("--lr", type=float, default=1e-3, help="learning rate (1e-3)")
    p.add_argument("--lr-a", type=float, default=1e-3,
                   help="learning rate of the autoregressive weights A (1e-3, as the original "
                        "CRBM code; the paper's text says 1e-5, at which A stays at its init)")
    p.add_argument("--ar-init", action=argparse.BooleanOptionalAction, default=True,
                   help="start layer 1's A and visible bias at the ridge AR(N) solution (default on; "
                        "--no-ar-init: 0.01 N(0,1) like every other weight)")
    p.add_argument("--lr2", type=float, help="learning rate of layer 2 (default: --lr)")
    p.add_argument("--lr-a2", type=float, default=1e-5,
                   help="learning rate of layer 2's A (1e-5, the paper's: layer 2's own hidden units "
                        "then carry the dynamics and generation does not lock into one gait; "
                        "docs/results.md)")
    p.add_argument("--hidden-bias-init", type=float, default=-1.0,
                   help="mean of the initial hidden biases (-1, as the original CRBM code; 0: "
                        "all parameters 0.01 N(0,1))")
    p.add_argument("--batch", type=int, default=100, help="minibatch frames (100)")
    p.add_argument("--norm", choices=("zscore", "sqrt", "innovation"), default="zscore",
                   help="scaling of the visible dims: zscore (the paper), or divide further by the "
                        "AR(N) one-step residual std (innovation) or its square root (sqrt)")
    p.add_argument("--gen-final", choices=("mean", "sample"), default="sample",
                   help="how generation ends the 2-layer Gibbs chain, recorded in model.json for "
                        "evaluate and export: sample (the last Gibbs state, default: the seeds "
                        "differ) or mean (a final mean-field step, the original code)")
    p.add_argument("--past-noise", type=float, default=0.0, help="std of noise added to past inputs")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--segments", help="BVH map body=J,head=J,left_foot=J,right_foot=J")
    p.add_argument("--markers", help="C3D map body=M1+M2+M3,head=...,left_foot=...,right_foot=...")
    add_bvh_options(p)
    p.add_argument("--fps", type=float, help="resample the data to this frame rate")
    p.add_argument("--mirror", action="store_true",
                   help="also train on the left-right mirror image of the data (no net turn)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoints in --out")
    p.add_argument("--checkpoint-every", type=int, default=10, metavar="EPOCHS")
    p.add_argument("--baseline-epochs", type=int, help="epochs of the static RBMs (default: --epochs)")
    p.add_argument("--no-baselines", action="store_true", help="skip the evaluation baselines")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return p


def _configs(args) -> list:
    base = TrainConfig(hidden=args.hidden, order=args.order, epochs=args.epochs, cd_k=args.cd,
                       lr=args.lr, lr_A=args.lr_a, hidden_bias_init=args.hidden_bias_init,
                       ar_init=args.ar_init,
                       batch_size=args.batch,
                       past_noise_std=args.past_noise, dtype=args.dtype,
                       checkpoint_every=args.checkpoint_every)
    return layer_configs(args.layers, base, args.hidden2, args.order2, args.epochs2, args.lr_a2,
                         args.lr2)


def _check_resume(out: Path) -> None:
    """``--resume`` needs the first layer's checkpoint (a later layer may start fresh)."""
    first = out / "checkpoint-layer1.npz"
    if not first.is_file():
        raise ModelError(f"--resume: no checkpoint to resume from in {out} ({first.name} is missing)",
                         hint="run the command without --resume to start training, or pass the "
                              "--out folder of the interrupted run")


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv[1:])
    from model_export.io import load_any

    check_out_dir(args.out, "--out")
    if args.resume:
        _check_resume(args.out)
    commit = code_commit()                  # the code as training starts
    datasets = [load_any(p, segments=args.segments, markers=args.markers, fps=args.fps,
                         bvh_units=args.bvh_units, bvh_up=args.bvh_up) for p in args.data]
    data = prepare_training_data(datasets, args.norm, args.order, mirror=args.mirror)
    configs = _configs(args)
    progress = not args.no_progress
    try:
        layers, histories = train_stack(data, configs, args.seed, args.out, "layer",
                                        args.resume, progress)
        model = build_model(data, layers, configs, histories,
                            {"seed": args.seed, "norm": args.norm,
                             "generation": {"final": args.gen_final},
                             "command": " ".join(["vpigeon", *argv]),
                             "code_commit": commit})
        save_model(args.out, model)
        if not args.no_baselines:
            static = [c if args.baseline_epochs is None else replace(c, epochs=args.baseline_epochs)
                      for c in configs]
            train_baselines(data, static, args.seed, args.out, args.resume, progress)
    except TrainingInterrupted as exc:
        print(f"interrupted: {exc}", file=sys.stderr)
        print(f"hint: {exc.hint}", file=sys.stderr)
        return 130
    print(f"model written to {args.out} ({len(data.frames_norm)} frames, "
          f"layers {args.layers}, epochs {[len(h) for h in histories]}, "
          f"final recon error {[round(h[-1], 4) for h in histories]})")
    return 0
