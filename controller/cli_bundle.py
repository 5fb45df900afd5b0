"""``vpigeon bundle check DIR``: verify a runtime bundle and print a summary.

Checks the manifest (format, schema version, dims, normalisation), every
file's size and sha256, the seed history, and that onnxruntime loads both
graphs with the inputs/outputs the dims call for and steps them once to
finite frames. Exits 0 when all is well, 2 (with the problem and a hint) otherwise.
"""

from __future__ import annotations

import argparse

import numpy as np

from vpigeon.errors import BundleError


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"vpigeon {prog}", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="action", required=True)
    check = sub.add_parser("check", help="verify a bundle and print a summary")
    check.add_argument("dir", help="bundle directory (vpigeon export --out)")
    return p


def _step_once(model) -> None:
    frame = np.zeros(model.bundle.n_visible, np.float32)
    model.step_generate(frame)
    known = np.ones(model.bundle.n_visible, bool)
    known[12:] = False                                  # feet missing
    model.step_fillin(frame, known, frame)
    if not np.all(np.isfinite(frame)):
        raise BundleError(f"{model.bundle.path}: the graphs load but a test step with precision "
                          f"{model.precision} gives non-finite frames", hint="re-train or re-export the model")


def check_bundle(directory: str) -> str:
    """Verify ``directory`` fully (every graph loads and steps) and return the summary; raises BundleError."""
    from controller.bundle import load_bundle
    from controller.runtime_model import RuntimeModel

    bundle = load_bundle(directory)
    precisions = ["float32"] + (["int8"] if bundle.has_graph("generate_int8") else [])
    for precision in precisions:
        _step_once(RuntimeModel(bundle, precision=precision))
    return (bundle.summary() + f"\n  runtime: loaded in onnxruntime; one generate ({', '.join(precisions)}) "
            "and one fill-in step OK")


def main(argv: list[str]) -> int:
    args = _parser(argv[0]).parse_args(argv[1:])
    print(check_bundle(args.dir))
    return 0
