"""``vpigeon export --model M --out BUNDLE_DIR``: write a runtime bundle (docs/bundle.md)."""

from __future__ import annotations

import argparse

from model_export.onnx_graphs import DEFAULT_FILLIN_ITERS


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"vpigeon {prog}", description=__doc__)
    p.add_argument("--model", required=True, help="model directory written by `vpigeon train --out`")
    p.add_argument("--out", required=True, help="bundle directory to write (replaced if it is a bundle)")
    p.add_argument("--weights", choices=("float16", "float32"), default="float16",
                   help="weight storage in the graphs (default float16; arithmetic is float32 either way)")
    p.add_argument("--int8", action="store_true",
                   help="also write generate_int8.onnx (layer 2 in int8: the fast runtime path; 2-layer only)")
    p.add_argument("--gibbs", type=int, default=None,
                   help="Gibbs iterations per generated frame (default: model.json 'gibbs', else 30)")
    p.add_argument("--fillin-iters", type=int, default=DEFAULT_FILLIN_ITERS,
                   help=f"conjugate-gradient iterations of the fill-in graph (default {DEFAULT_FILLIN_ITERS})")
    p.add_argument("--final", choices=("mean", "sample"),
                   help="end of the 2-layer Gibbs chain: mean (a final mean-field step, the original "
                        "code) or sample (the last Gibbs state); default: model.json "
                        "'generation.final', else mean")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str]) -> int:
    args = _parser(argv[0]).parse_args(argv[1:])
    from controller.bundle import load_bundle
    from model_export.export import export_model_dir
    from model_export.inference import DEFAULT_GIBBS, load_model

    gibbs = args.gibbs or int(load_model(args.model).meta.get("gibbs", DEFAULT_GIBBS))
    export_model_dir(args.model, args.out, gibbs=gibbs, fillin_iters=args.fillin_iters,
                     weights=args.weights, int8=args.int8, progress=not args.quiet,
                     final=args.final)
    print(load_bundle(args.out).summary())
    return 0
