"""``vpigeon ctl``: talk to a running daemon over its control socket.

    vpigeon ctl [--socket PATH | --config rig.toml] status
    vpigeon ctl start [--mode generate] [--seed 7] [--trial FILE]
    vpigeon ctl mode playback --trial FILE      (or: mode generate --seed 3, mode hold, mode blank)
    vpigeon ctl mode closedloop --behaviour approach   (a [[behaviour]] of the rig config)
    vpigeon ctl stall --ms 200 [--frame N]      (inject a stall: tests, watchdog checks)
    vpigeon ctl stop | shutdown

Prints the daemon's JSON reply; exits 0 when it says ok, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from controller import config
from controller.control import request
from controller.records import MODE_LABELS


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vpigeon ctl", description="Control a running rig daemon.")
    p.add_argument("--socket", help="control socket path (default: control.socket of --config)")
    p.add_argument("--config", help="rig TOML file to read control.socket from")
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("status")
    for name in ("start", "mode"):
        s = sub.add_parser(name)
        if name == "mode":
            s.add_argument("mode", choices=MODE_LABELS)
        else:
            s.add_argument("--mode", choices=MODE_LABELS)
        s.add_argument("--seed", type=int)
        s.add_argument("--trial", help="playback trial (.npz container)")
        s.add_argument("--behaviour", help="closedloop: the behaviour's name (default: tracking.behaviour)")
    s = sub.add_parser("stall")
    s.add_argument("--ms", type=float, default=100.0)
    s.add_argument("--frame", type=int)
    sub.add_parser("stop")
    sub.add_parser("shutdown")
    return p


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv[1:])
    if args.socket:
        path = Path(args.socket)
    else:
        path = (config.load(args.config) if args.config else config.RigConfig()).control.socket
    fields = {k: v for k, v in vars(args).items()
              if k not in ("socket", "config", "cmd") and v is not None}
    if "trial" in fields:
        fields["trial"] = str(Path(fields["trial"]).resolve())
    reply = request(path, args.cmd, **fields)
    print(json.dumps(reply, indent=2))
    return 0 if reply.get("ok") else 1
