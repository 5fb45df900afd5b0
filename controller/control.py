"""The control socket: a Unix domain stream socket (mode 0660) speaking JSON lines.

Each request is one JSON object on one line, ``{"cmd": NAME, ...args}``;
each reply is one JSON object on one line with ``"ok": true|false`` (and
``"error"``/``"hint"`` when false). ``status`` is answered from the loop's
counters directly; every other command goes to the loop's command queue and
is answered once the loop has applied it (between two slots), or with an
error after ``reply_timeout_s``.

Commands: ``status``, ``start {mode, seed, trial}``, ``mode {mode, seed,
trial}``, ``stall {ms, frame}`` (inject a stall; tests and watchdog checks),
``stop``, ``shutdown``. Built on :mod:`socketserver` (one thread per client).
"""

from __future__ import annotations

import json
import os
import queue
import socket
import socketserver
import threading
from pathlib import Path

from vpigeon.errors import VPigeonError

LOOP_COMMANDS = ("start", "mode", "stall", "stop", "shutdown")


class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        for line in self.rfile:
            if not line.strip():
                continue
            reply = self.server.control.handle_line(line)
            self.wfile.write((json.dumps(reply) + "\n").encode())
            self.wfile.flush()


class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True


class ControlServer:
    """Serve the control socket for a :class:`controller.loop.RigLoop`.

    Parameters
    ----------
    path : str or Path
        Socket path; a stale socket file is replaced.
    loop : RigLoop
    reply_timeout_s : float
    """

    def __init__(self, path, loop, reply_timeout_s: float = 10.0):
        self.path = Path(path)
        self.loop = loop
        self.reply_timeout_s = reply_timeout_s
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_socket():
            _refuse_if_live(self.path)
            self.path.unlink()
        old = os.umask(0o117)
        try:
            self._server = _Server(str(self.path), _Handler)
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        self._server.control = self
        self._thread = threading.Thread(target=self._server.serve_forever, name="vpigeon-control",
                                        kwargs={"poll_interval": 0.1}, daemon=True)

    def start(self) -> "ControlServer":
        self._thread.start()
        return self

    def handle_line(self, line: bytes) -> dict:
        try:
            request = json.loads(line)
            if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
                raise ValueError('expected {"cmd": NAME, ...}')
        except ValueError as exc:
            return {"ok": False, "error": f"bad request: {exc}"}
        cmd = request.pop("cmd")
        if cmd == "status":
            return {"ok": True, **self.loop.status()}
        if cmd not in LOOP_COMMANDS:
            return {"ok": False, "error": f"unknown command {cmd!r}",
                    "hint": f"commands: status, {', '.join(LOOP_COMMANDS)}"}
        answer: queue.SimpleQueue = queue.SimpleQueue()
        self.loop.submit(cmd, request, answer.put)
        try:
            return answer.get(timeout=self.reply_timeout_s)
        except queue.Empty:
            return {"ok": False, "error": f"the loop did not apply {cmd!r} within "
                    f"{self.reply_timeout_s:g} s (it is stalled or shutting down)"}

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def _refuse_if_live(path: Path) -> None:
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(str(path))
    except OSError:
        return  # stale
    finally:
        probe.close()
    raise VPigeonError(f"{path}: another vpigeon daemon is listening on this control socket",
                       hint="stop it first (`vpigeon ctl shutdown`) or set control.socket elsewhere")


def request(path, cmd: str, timeout_s: float = 15.0, **args) -> dict:
    """Send one command to a daemon and return its reply (client side)."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        sock.connect(str(path))
    except OSError as exc:
        sock.close()
        raise VPigeonError(f"{path}: cannot connect to the control socket ({exc.strerror or exc})",
                           hint="is the daemon running (`vpigeon run --config rig.toml`)? "
                                "check control.socket in the config") from None
    with sock, sock.makefile("rwb") as fh:
        fh.write((json.dumps({"cmd": cmd, **args}) + "\n").encode())
        fh.flush()
        line = fh.readline()
    if not line:
        raise VPigeonError(f"{path}: the daemon closed the connection without a reply")
    return json.loads(line)
