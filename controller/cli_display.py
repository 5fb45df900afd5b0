"""``vpigeon display list [--json] [--display :N]``: the monitors a window target can use.

Every X screen of the display and every lit RandR output on it
(:mod:`controller.render.monitors`): index, name (``DISPLAY/OUTPUT``), position,
size in px and mm, current refresh rate and the EDID identity. Put the index or
the name into ``display.monitor`` of the rig config.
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
    return p


def main(argv: list[str]) -> int:
    """Entry point; ``argv[0]`` is the command name (``display``)."""
    from controller.render.monitors import format_table, list_monitors

    args = _parser().parse_args(argv[1:])
    monitors = list_monitors(args.display)
    if args.json:
        print(json.dumps([m.as_dict() for m in monitors], indent=2))
    else:
        print("\n".join(format_table(monitors)))
        print("(* = primary; set display.monitor to an index or a name from this list)")
    return 0
