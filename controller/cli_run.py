"""``vpigeon run --config rig.toml [--seconds S]``: the rig daemon."""

from __future__ import annotations


from controller import config
from controller.daemon import Daemon
from vpigeon.cliutil import ArgumentParser


def main(argv: list[str]) -> int:
    parser = ArgumentParser(prog="vpigeon run", description=(
        "Run the rig daemon: loop, control socket, session log. Without --seconds it runs "
        "until `vpigeon ctl shutdown`, SIGTERM or SIGINT."))
    parser.add_argument("--config", required=True, help="rig TOML file (see docs/example-rig.toml)")
    parser.add_argument("--seconds", type=float, default=None,
                        help="start a session at once, run it this long, then exit")
    args = parser.parse_args(argv[1:])
    cfg = config.load(args.config)
    return Daemon(cfg, seconds=args.seconds).run()
