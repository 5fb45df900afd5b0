"""A small sd_notify(3) client: datagrams to ``$NOTIFY_SOCKET`` (own implementation).

Supports path sockets and abstract sockets (``@name`` -> leading NUL). Sends
are non-blocking and never raise: a full or vanished socket only counts in
``failed`` (the loop must not stall on systemd).

The watchdog is driven by the loop itself: the loop calls
:meth:`SdNotifier.watchdog` once per slot with the current time, and a
``WATCHDOG=1`` goes out when the last one is at least ``WATCHDOG_USEC / 2``
old. When the loop stalls, no pings go out and systemd restarts the service.
Without ``WATCHDOG_USEC`` (not under systemd's watchdog) no pings are sent.
"""

from __future__ import annotations

import os
import socket
import threading
import time

_WATCHDOG = b"WATCHDOG=1"


class SdNotifier:
    """Notifier for ``$NOTIFY_SOCKET`` (a no-op when it is not set).

    Parameters
    ----------
    environ : mapping, optional
        Environment to read ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and
        ``WATCHDOG_PID`` from (default ``os.environ``).
    """

    def __init__(self, environ=None):
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        if address.startswith("@"):
            address = "\0" + address[1:]
        self.address = address or None
        self.sent = 0
        self.failed = 0
        self._sock = None
        if self.address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_interval_ns = int(usec) * 1000 // 2 if usec.isdigit() and mine else 0
        self._last_ping_ns = -(2**62)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, message: bytes | str) -> bool:
        """Send one datagram; True when it went out."""
        if self._sock is None:
            return False
        data = message.encode() if isinstance(message, str) else message
        try:
            self._sock.sendto(data, self.address)
        except OSError:
            self.failed += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.send("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, text: str) -> bool:
        return self.send(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.send("STOPPING=1")

    def watchdog(self, now_ns: int) -> None:
        """Called by the loop every slot: ping when half the watchdog period has passed."""
        if self.watchdog_interval_ns and now_ns - self._last_ping_ns >= self.watchdog_interval_ns:
            self._last_ping_ns = now_ns
            self.send(_WATCHDOG)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class NotifyListener:
    """The receiving end of NOTIFY_SOCKET, standing in for systemd (tests, benchmarks).

    Records ``(monotonic s, message)`` of every datagram from a thread; a path
    starting with ``@`` is an abstract socket, as in :func:`notify`.
    """

    def __init__(self, path: "os.PathLike | str"):
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path if not self.path.startswith("@") else "\0" + self.path[1:])
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode()))

    def wait_for(self, text: str, timeout_s: float = 30.0) -> float:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for t, msg in list(self.messages):
                if text in msg:
                    return t
            time.sleep(0.02)
        raise AssertionError(f"no {text!r} on the notify socket; got {self.messages[-5:]}")

    def times_of(self, text: str) -> list[float]:
        return [t for t, msg in list(self.messages) if text in msg]

    def close(self):
        self._stop = True
        self.sock.close()
