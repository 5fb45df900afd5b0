"""``vpigeon replay SESSION [--bundle DIR]``: regenerate and verify a session bit for bit."""

from __future__ import annotations

from pathlib import Path

from controller.replay import replay
from vpigeon.cliutil import ArgumentParser


def main(argv: list[str]) -> int:
    p = ArgumentParser(prog="vpigeon replay", description=(
        "Regenerate the model frames of a session from its logged seed, bundle and mode "
        "changes, and check they equal the logged poses bit for bit. Exit 0 when they do."))
    p.add_argument("session", type=Path)
    p.add_argument("--bundle", type=Path, help="bundle directory (default: the logged one)")
    args = p.parse_args(argv[1:])
    result = replay(args.session, args.bundle)
    for note in result.notes:
        print(f"note: {note}")
    if result.ok:
        print(f"replay OK: {result.frames} frames match bit for bit")
        return 0
    print(f"replay MISMATCH: {result.mismatches} of {result.frames} frames differ; first at frame "
          f"{result.first_mismatch}, max abs diff {result.max_abs_diff:.3g}")
    return 1
