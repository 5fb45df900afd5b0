"""``vpigeon display list|xauth|wait``: the monitors a window target can use, the rig's X server.

``list [--json] [--display :N]``: every X screen of the display and every lit RandR output on it
(:mod:`controller.render.monitors`): index, name (``DISPLAY/OUTPUT``), position,
size in px and mm, current refresh rate and the EDID identity. Put the index or
the name into ``display.monitor`` of the rig config.

``xauth FILE --display :0 [--group G]`` writes a fresh X cookie file and ``wait
--display :0`` blocks until that X server accepts connections: the start and
readiness steps of ``systemd/vpigeon-x.service`` (:mod:`controller.render.xauth`).
"""

from __future__ import annotations

import json

from vpigeon.cliutil import ArgumentParser


def _parser() -> ArgumentParser:
    p = ArgumentParser(prog="vpigeon display", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    lst = sub.add_parser("list", help="list the monitors of every X screen (index, name, mode, EDID)")
    lst.add_argument("--json", action="store_true", help="print JSON instead of a table")
    lst.add_argument("--display", help="X display to look at (default $DISPLAY), e.g. :0")
    xa = sub.add_parser("xauth", help="write a fresh X cookie file (the rig X server's -auth FILE)")
    xa.add_argument("file", help="cookie file to write (mode 0640)")
    xa.add_argument("--display", required=True, help="X display the cookie is for, e.g. :0")
    xa.add_argument("--group", help="group that may read it (the daemon's, e.g. vpigeon)")
    wait = sub.add_parser("wait", help="wait until an X server accepts connections")
    wait.add_argument("--display", required=True, help="X display, e.g. :0")
    wait.add_argument("--timeout", type=float, default=20.0, help="seconds (20)")
    return p


def main(argv: list[str]) -> int:
    """Entry point; ``argv[0]`` is the command name (``display``)."""
    from controller.render.monitors import format_table, list_monitors

    args = _parser().parse_args(argv[1:])
    if args.action == "xauth":
        from controller.render.xauth import write_xauthority
        print(f"wrote the X cookie for {args.display} to {write_xauthority(args.file, args.display, args.group)}")
        return 0
    if args.action == "wait":
        from controller.render.xauth import wait_for_display
        print(f"X server {args.display} is up ({wait_for_display(args.display, args.timeout):.1f} s)")
        return 0
    monitors = list_monitors(args.display)
    if args.json:
        print(json.dumps([m.as_dict() for m in monitors], indent=2))
    else:
        print("\n".join(format_table(monitors)))
        print("(* = primary; set display.monitor to an index or a name from this list)")
    return 0
