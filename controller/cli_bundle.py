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


def check_bundle(directory: str) -> str:
    """Verify ``directory`` fully and return the summary; raises BundleError."""
    from controller.runtime_model import RuntimeModel

    model = RuntimeModel.load(directory)
    frame = np.zeros(model.bundle.n_visible, np.float32)
    model.step_generate(frame)
    known = np.ones(model.bundle.n_visible, bool)
    known[12:] = False
    model.step_fillin(frame, known, frame)
    if not np.all(np.isfinite(frame)):
        raise BundleError(f"{directory}: the graphs load but a test step gives non-finite frames",
                          hint="re-train or re-export the model")
    return model.bundle.summary() + "\n  runtime: loaded in onnxruntime, one generate and one fill-in step OK"


def main(argv: list[str]) -> int:
    args = _parser(argv[0]).parse_args(argv[1:])
    print(check_bundle(args.dir))
    return 0
