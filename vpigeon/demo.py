"""``vpigeon demo`` (what ``make demo`` runs): the rig on the bundled default model.

Runs the daemon headless with the simulated sync device (``sim://``) on the
bundled paper-size model for about 20 s at 120 Hz, then prints the session
summary (frames, drops, lateness percentiles, time per stage) and writes a
preview image. Everything goes to ``demo-out/`` (or ``--out``).
"""

from __future__ import annotations

from pathlib import Path

from vpigeon.cliutil import ArgumentParser


def main(argv: list[str]) -> int:
    parser = ArgumentParser(prog="vpigeon demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="demo-out", help="output directory (default: demo-out)")
    parser.add_argument("--seconds", type=float, default=20.0, help="session length (default: 20)")
    parser.add_argument("--bundle", default=None, help="runtime bundle (default: controller/default_bundle)")
    args = parser.parse_args(argv[1:])
    from controller.rig_demo import run_demo

    summary = run_demo(args.out, seconds=args.seconds, bundle=Path(args.bundle) if args.bundle else None)
    print(f"\ndemo done: session log and preview in {Path(args.out).resolve()}")
    return 0 if summary.get("frames", 1) else 1
