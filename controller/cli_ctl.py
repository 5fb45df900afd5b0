"""``vpigeon ctl``: talk to a running daemon over its control socket.

    vpigeon ctl [--socket PATH | --config rig.toml] [--json] [--wait S] COMMAND
    vpigeon ctl status
    vpigeon ctl start [--mode generate] [--seed 7] [--trial FILE]
                      [--subject ID] [--condition NAME] [--notes TEXT]
    vpigeon ctl mode playback --trial FILE      (or: mode generate --seed 3, mode hold, mode blank)
    vpigeon ctl mode closedloop --behaviour approach   (a [[behaviour]] of the rig config)
    vpigeon ctl stall --ms 200 [--frame N]      (inject a stall: tests, watchdog checks)
    vpigeon ctl stop | shutdown

Prints one readable line (``--json``: the daemon's JSON reply). Exit 0 when
the daemon says ok; otherwise ``error:`` / ``hint:`` on stderr and exit 2.
``--wait S`` waits up to S seconds for the daemon's socket first (scripts
that start the daemon and talk to it at once).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from controller import config
from controller.config import MODES
from controller.control import request
from vpigeon.cliutil import ArgumentParser
from vpigeon.errors import VPigeonError

_DEFAULT_HINT = "`vpigeon ctl status` shows the daemon's state"


def _parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="vpigeon ctl", description="Control a running rig daemon.")
    p.add_argument("--socket", help="control socket path (default: control.socket of --config)")
    p.add_argument("--config", help="rig TOML file to read control.socket from")
    p.add_argument("--json", action="store_true", help="print the daemon's JSON reply")
    p.add_argument("--wait", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for the daemon's socket (default 0: fail at once)")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    json_again = dict(action="store_true", default=argparse.SUPPRESS, help="as ctl --json")
    sub.add_parser("status", help="state, session, frames, drops").add_argument("--json", **json_again)
    for name in ("start", "mode"):
        s = sub.add_parser(name, help="open a session" if name == "start" else "switch mode")
        if name == "mode":
            s.add_argument("mode", choices=MODES)
        else:
            s.add_argument("--mode", choices=MODES)
            s.add_argument("--subject", help="the live bird's ID (stored in the session)")
            s.add_argument("--condition", help="the experimental condition (stored in the session)")
            s.add_argument("--notes", help="free text stored in the session")
        s.add_argument("--seed", type=int)
        s.add_argument("--trial", help="playback trial (.npz container)")
        s.add_argument("--behaviour", help="closedloop: the behaviour's name (default: tracking.behaviour)")
        s.add_argument("--json", **json_again)
    s = sub.add_parser("stall", help="inject a stall (tests, watchdog checks)")
    s.add_argument("--ms", type=float, default=100.0)
    s.add_argument("--frame", type=int)
    s.add_argument("--json", **json_again)
    sub.add_parser("stop", help="end the session").add_argument("--json", **json_again)
    sub.add_parser("shutdown", help="end the session and the daemon").add_argument("--json", **json_again)
    return p


def socket_path(args) -> Path:
    """The control socket: ``--socket``, else ``control.socket`` of ``--config``, else the default."""
    if args.socket:
        return Path(args.socket)
    return (config.load(args.config) if args.config else config.RigConfig()).control.socket


def wait_for_socket(path: Path, seconds: float) -> None:
    """Poll ``status`` until the daemon answers or ``seconds`` pass (then the last error)."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            request(path, "status", timeout_s=5.0)
            return
        except VPigeonError:
            if time.monotonic() >= deadline:
                raise
        time.sleep(0.1)


def describe(cmd: str, reply: dict) -> str:
    """One readable line for a successful reply."""
    if cmd == "status":
        return describe_status(reply)
    if cmd == "start":
        return f"session started: {reply.get('session') or '(no log)'}"
    if cmd == "mode":
        return f"mode {reply.get('mode')} from frame {reply.get('frame')}"
    if cmd == "stall":
        return f"stall of {reply.get('stall_ms'):g} ms at frame {reply.get('stall_at')}"
    if cmd in ("stop", "shutdown"):
        done = (f"{reply['session']}: {reply.get('frames')} frames, {reply.get('presented')} presented, "
                f"{reply.get('dropped')} dropped" if reply.get("session") else "no session was running")
        return f"{'session stopped' if cmd == 'stop' else 'daemon shutting down'}; {done}"
    return json.dumps(reply)


def describe_status(st: dict) -> str:
    if st.get("state") == "running":
        return (f"running: mode {st.get('mode')}, frame {st.get('frame')}, presented {st.get('presented')}, "
                f"dropped {st.get('dropped')}; session {st.get('session')}")
    text = f"{st.get('state')} ({st.get('sessions_done', 0)} session(s) done)"
    last = st.get("last_session")
    if last:
        text += (f"; last session {last.get('session')}: {last.get('frames')} frames, "
                 f"{last.get('dropped')} dropped")
    return text


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv[1:])
    path = socket_path(args)
    fields = {k: v for k, v in vars(args).items()
              if k not in ("socket", "config", "cmd", "json", "wait") and v is not None}
    if "trial" in fields:
        fields["trial"] = str(Path(fields["trial"]).resolve())
    if args.wait > 0:
        wait_for_socket(path, args.wait)
    reply = request(path, args.cmd, **fields)
    if args.json:
        print(json.dumps(reply, indent=2))
    if not reply.get("ok"):
        error = VPigeonError(f"daemon refused `{args.cmd}`: {reply.get('error', 'no reason given')}",
                             hint=reply.get("hint") or _DEFAULT_HINT)
        if args.json:
            print(f"error: {error}\nhint: {error.hint}", file=sys.stderr)
            return 2
        raise error
    if not args.json:
        print(describe(args.cmd, reply))
    return 0
