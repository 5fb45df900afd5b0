"""Serve a simulated device (a ``sim://`` transport) on a pty or a TCP socket.

``vpigeon device virtual --kind sim`` uses :class:`PtyDeviceServer`, so any
program that opens a serial port (the rig, a terminal, another language) can
talk to the Python virtual device; the tests use both servers to run the one
transport suite over real ptys and sockets.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import tty

from firmware_bridge.transports import DisconnectedError
from firmware_bridge.transports.sim import SimTransport


class _Bridge:
    """Two threads copying bytes between a file-like endpoint and a SimTransport."""

    def __init__(self, device: SimTransport, fileno: int, recv, send):
        self.device, self._fileno, self._recv, self._send = device, fileno, recv, send
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._to_device, daemon=True, name="vpigeon-sim-rx"),
                         threading.Thread(target=self._from_device, daemon=True, name="vpigeon-sim-tx")]
        self.device.open()
        for t in self._threads:
            t.start()

    def _to_device(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._fileno], [], [], 0.05)
                if not ready:
                    continue
                data = self._recv()
            except (OSError, ValueError):
                return
            if not data:
                return  # peer closed
            try:
                self.device.write(data)
            except DisconnectedError:
                self._reopen()

    def _from_device(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.device.read(0.05)
            except DisconnectedError:
                self._reopen()
                continue
            if data:
                try:
                    self._send(data)
                except OSError:
                    return

    def _reopen(self) -> None:
        """The simulated device was unplugged: it comes back (rebooted) after its reconnect time."""
        self._stop.wait(0.02)
        try:
            self.device.open()
        except DisconnectedError:
            pass

    def wait_peer_closed(self) -> None:
        """Block until the endpoint's peer has closed (or :meth:`stop` was called)."""
        self._threads[0].join()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        self.device.close()


class PtyDeviceServer:
    """A simulated device behind a new pseudo-terminal.

    Parameters
    ----------
    url : str
        ``sim://...`` URL with the device and link parameters.

    Attributes
    ----------
    path : str
        The pty slave path (``/dev/pts/N``) to open as a serial port.
    """

    def __init__(self, url: str = "sim://"):
        self.device = SimTransport(url)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._bridge = _Bridge(self.device, self._master, lambda: os.read(self._master, 4096), self._write_all)

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._master, view)
            view = view[n:]

    def close(self) -> None:
        """Stop serving; a client's next read fails as if the cable was pulled."""
        self._bridge.stop()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "PtyDeviceServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SocketDeviceServer:
    """A simulated device on ``socket://127.0.0.1:PORT`` (one client at a time)."""

    def __init__(self, url: str = "sim://"):
        self.device = SimTransport(url)
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"
        self._conn: socket.socket | None = None
        self._bridge: _Bridge | None = None
        self._lock = threading.Lock()
        self._closed = False
        self._accept = threading.Thread(target=self._serve, daemon=True, name="vpigeon-sim-accept")
        self._accept.start()

    def _serve(self) -> None:
        """Serve clients one after the other (a client that reconnects finds the device again)."""
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return  # listener closed
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:  # close() may have run while accept() was returning
                if self._closed:
                    conn.close()
                    return
                self._conn = conn
                self._bridge = _Bridge(self.device, conn.fileno(), lambda c=conn: c.recv(4096), conn.sendall)
            self._bridge.wait_peer_closed()
            self._bridge.stop()
            conn.close()

    def close(self) -> None:
        """Stop serving; a connected client's next read fails as if the cable was pulled."""
        with self._lock:
            self._closed = True
        try:
            self._listener.shutdown(socket.SHUT_RDWR)  # wakes a blocked accept() on Linux
        except OSError:
            pass
        self._listener.close()
        if self._bridge is not None:
            self._bridge.stop()
        if self._conn is not None:
            try:
                self._conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self._conn.close()
