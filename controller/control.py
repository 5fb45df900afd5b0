"""The control socket: a Unix domain stream socket (mode 0660) speaking JSON lines.

Each request is one JSON object on one line, ``{"cmd": NAME, ...args}``;
each reply is one JSON object on one line with ``"ok": true|false`` (and
``"error"``/``"hint"`` when false). The commands and their arguments are the
table in :mod:`controller.commands`; a request is checked against it before
it reaches the loop. ``status`` is answered from the loop's counters at
once; every other command goes to the loop's command queue and is answered
once the loop has applied it (between two slots), or with an error after
``reply_timeout_s``.

Limits (so that no client can crash or starve the daemon):

- one thread for every client (:mod:`selectors`), at most ``max_clients``
  connected; one more is sent an error line and closed;
- a request line is at most ``max_line_bytes`` (64 KiB); a longer one gets
  an error reply and the connection is closed (memory stays bounded);
- UTF-8 only, JSON nesting at most :data:`controller.commands.MAX_DEPTH`
  deep, no NaN/Infinity, no duplicate keys (:func:`controller.commands.parse_line`);
- one request in flight per client (replies come back in order); a client
  silent for ``idle_timeout_s`` is closed; one that does not read its
  replies is closed once ``max_line_bytes`` of them are queued.
"""

from __future__ import annotations

import json
import os
import queue
import selectors
import socket
import threading
import time
from pathlib import Path

from controller.commands import COMMANDS, CommandError, parse_line
from vpigeon.errors import VPigeonError

#: commands the loop applies (all but ``status``)
LOOP_COMMANDS = tuple(c for c in COMMANDS if c != "status")


class _Client:
    """One connection: its socket, input buffer, queued output, request in flight."""

    def __init__(self, sock: socket.socket, now: float):
        self.sock = sock
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.pending: tuple[int, float] | None = None  # (request id, reply deadline)
        self.last_active = now
        self.eof = False
        self.close_after_reply = False
        self.events = 0  # selector events registered now
        self.closed = False


class ControlServer:
    """Serve the control socket for a :class:`controller.loop.RigLoop` (one thread).

    Parameters
    ----------
    path : str or Path
        Socket path; a stale socket file is replaced.
    loop : RigLoop
        Needs ``status()`` and ``submit(name, args, reply)``.
    reply_timeout_s : float
        How long a command waits for the loop.
    max_clients : int
        Connections served at once.
    max_line_bytes : int
        Longest request line.
    idle_timeout_s : float
        A connection with no request for this long is closed.
    """

    def __init__(self, path, loop, reply_timeout_s: float = 10.0, max_clients: int = 16,
                 max_line_bytes: int = 65536, idle_timeout_s: float = 60.0):
        self.path = Path(path)
        self.loop = loop
        self.reply_timeout_s = reply_timeout_s
        self.max_clients, self.max_line_bytes = max_clients, max_line_bytes
        self.idle_timeout_s = idle_timeout_s
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_socket():
            _refuse_if_live(self.path)
            self.path.unlink()
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o117)
        try:
            self._listener.bind(str(self.path))
        except OSError:
            self._listener.close()
            raise
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        self._listener.listen(socket.SOMAXCONN)  # the kernel queue; past max_clients each is told and closed
        self._listener.setblocking(False)
        self._wake_r, self._wake_w = socket.socketpair()
        for s in (self._wake_r, self._wake_w):
            s.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listener, selectors.EVENT_READ, None)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._clients: dict[int, _Client] = {}  # by fileno
        self._answers: queue.SimpleQueue = queue.SimpleQueue()  # (client fileno, request id, reply)
        self._next_id = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="vpigeon-control", daemon=True)

    def start(self) -> "ControlServer":
        self._thread.start()
        return self

    @property
    def clients(self) -> int:
        """Connections open now."""
        return len(self._clients)

    # -- one request -------------------------------------------------------
    def handle_line(self, line: bytes) -> dict | tuple[str, dict]:
        """Decode and check one request line.

        Returns the reply (a dict) for what can be answered at once (an error,
        ``status``), else ``(command, args)`` to hand to the loop.
        """
        try:
            cmd, args = parse_line(line)
        except CommandError as exc:
            return {"ok": False, "error": str(exc), "hint": exc.hint}
        if cmd == "status":
            return {"ok": True, **self.loop.status()}
        return cmd, args

    # -- the server thread ---------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            for key, events in self._sel.select(timeout=0.1):
                sock = key.fileobj
                if sock is self._listener:
                    self._accept()
                elif sock is self._wake_r:
                    self._drain_wake()
                else:
                    client = self._clients.get(key.fd)
                    if client is not None and events & selectors.EVENT_READ:
                        self._read(client)
                    if client is not None and not client.closed and events & selectors.EVENT_WRITE:
                        self._write(client)
            self._deliver_answers()
            self._expire(time.monotonic())

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # e.g. EMFILE: the client sees a reset; the server goes on
        sock.setblocking(False)
        if len(self._clients) >= self.max_clients:
            reply = {"ok": False, "error": f"too many control clients ({self.max_clients} connected)",
                     "hint": "close idle `vpigeon ctl` connections and retry"}
            try:
                sock.send(_encode(reply))
            except OSError:
                pass
            sock.close()
            return
        client = _Client(sock, time.monotonic())
        self._clients[sock.fileno()] = client
        self._update(client)

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(client)
            return
        client.last_active = time.monotonic()
        if not data:
            client.eof = True
        elif not client.close_after_reply:
            client.inbuf += data
        self._next_request(client)

    def _next_request(self, client: _Client) -> None:
        """Answer buffered lines until one goes to the loop (one request in flight per client)."""
        while not client.closed and client.pending is None and not client.close_after_reply:
            end = client.inbuf.find(b"\n", 0, self.max_line_bytes + 1)
            if end < 0:
                if len(client.inbuf) > self.max_line_bytes:
                    client.inbuf.clear()
                    client.close_after_reply = True
                    self._send(client, {"ok": False, "error": f"request line longer than "
                                        f"{self.max_line_bytes} bytes; connection closed",
                                        "hint": "send one JSON object per line"})
                    self._drop(client)  # what it sends next is not read: memory stays bounded
                    return
                break
            line = bytes(client.inbuf[:end])
            del client.inbuf[:end + 1]
            if not line.strip():
                continue
            result = self.handle_line(line)
            if isinstance(result, dict):
                self._send(client, result)
            else:
                self._submit(client, *result)
        self._update(client)
        self._maybe_close(client)

    def _submit(self, client: _Client, cmd: str, args: dict) -> None:
        self._next_id += 1
        rid, fd = self._next_id, client.sock.fileno()
        client.pending = (rid, time.monotonic() + self.reply_timeout_s)

        def reply(answer: dict, fd=fd, rid=rid) -> None:  # called by the loop thread
            self._answers.put((fd, rid, answer))
            try:
                self._wake_w.send(b"\0")
            except OSError:
                pass  # the wake-up pipe is full: the server is waking anyway

        self.loop.submit(cmd, args, reply)

    def _deliver_answers(self) -> None:
        while not self._answers.empty():
            fd, rid, answer = self._answers.get()
            client = self._clients.get(fd)
            if client is None or client.pending is None or client.pending[0] != rid:
                continue  # timed out already, or the client went away
            client.pending = None
            self._send(client, answer)
            self._next_request(client)

    def _expire(self, now: float) -> None:
        for client in list(self._clients.values()):
            if client.pending is not None and now > client.pending[1]:
                client.pending = None
                self._send(client, {"ok": False, "error": "the loop did not apply the command within "
                                    f"{self.reply_timeout_s:g} s (it is stalled or shutting down)",
                                    "hint": "check `vpigeon ctl status`; the command may still be applied"})
                self._next_request(client)
            elif client.pending is None and now - client.last_active > self.idle_timeout_s:
                self._drop(client)

    def _send(self, client: _Client, reply: dict) -> None:
        if client.closed:
            return
        client.outbuf += _encode(reply)
        if len(client.outbuf) > self.max_line_bytes:
            self._drop(client)  # it does not read its replies
            return
        self._write(client)

    def _write(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.outbuf)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(client)
            return
        del client.outbuf[:sent]
        client.last_active = time.monotonic()
        self._update(client)
        self._maybe_close(client)

    def _update(self, client: _Client) -> None:
        """Register the events the client needs now: no reading while its buffer is full."""
        full = client.pending is not None and len(client.inbuf) > self.max_line_bytes
        events = ((0 if full or client.eof else selectors.EVENT_READ)
                  | (selectors.EVENT_WRITE if client.outbuf else 0))
        if events == client.events or client.closed:
            return
        if client.events == 0:
            self._sel.register(client.sock, events, None)
        elif events == 0:
            self._sel.unregister(client.sock)
        else:
            self._sel.modify(client.sock, events, None)
        client.events = events

    def _maybe_close(self, client: _Client) -> None:
        if client.closed or client.outbuf or client.pending is not None:
            return
        if client.close_after_reply or (client.eof and b"\n" not in client.inbuf):
            self._drop(client)

    def _drop(self, client: _Client) -> None:
        if client.closed:
            return
        client.closed = True
        del self._clients[client.sock.fileno()]
        if client.events:
            self._sel.unregister(client.sock)
        client.sock.close()

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, InterruptedError):
            pass

    def close(self) -> None:
        """Stop the thread, close every connection and remove the socket file."""
        self._stop.set()
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for client in list(self._clients.values()):
            self._drop(client)
        self._sel.close()
        for s in (self._listener, self._wake_r, self._wake_w):
            s.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def _encode(reply: dict) -> bytes:
    return (json.dumps(reply) + "\n").encode()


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


def request(path, cmd: str, /, timeout_s: float = 15.0, **args) -> dict:
    """Send one command to a daemon and return its reply (client side).

    ``path`` and ``cmd`` are positional, so a ``start`` request can carry its
    own ``path=`` argument (the session file name).
    """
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
