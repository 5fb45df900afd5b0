"""Serial transports through pyserial: real ports, ptys, ``loop://``, ``socket://``.

URL forms
---------
``serial:///dev/ttyACM0?baudrate=500000``
    a device path; ``/dev/serial/by-id/...`` paths survive a replug, because
    the symlink is re-resolved on every ``open``.
``serial://?serial_number=ABC123[&vid=2341&pid=0043]``
    the port is looked up with ``serial.tools.list_ports`` on every ``open``,
    so a device that comes back under a new ``/dev/ttyACMn`` name is found.
``/dev/pts/7``
    a plain path (pty or device).
``loop://``, ``socket://host:port``
    pyserial's own URL handlers.

Query keys: ``baudrate`` (default 500000), ``low_latency`` (1 = ask the driver
for low-latency mode, the default; FTDI's 16 ms latency timer drops to 1 ms),
``dtr`` (0 keeps DTR low, so boards that reset on DTR do not), ``reset_wait_s``
(seconds to wait after opening, for boards that reset; default 0),
``write_timeout_s`` (default 1), ``serial_number``, ``vid``/``pid`` (hex).
Each value is checked (:data:`QUERY_RULES`); a bad or unknown one is a
:class:`~firmware_bridge.transports.TransportError` naming the parameter
(pyserial's own URL handlers keep their own options).
"""

from __future__ import annotations

import os
import socket
from urllib.parse import urlsplit

import serial
from serial.tools import list_ports

from firmware_bridge.transports import DisconnectedError, TransportError, parse_query
from vpigeon.values import Flag, Num, Text

DEFAULT_BAUDRATE = 500_000
_PASS_THROUGH = ("loop", "socket", "rfc2217", "spy")
#: the URL query keys and what each must be
QUERY_RULES = {
    "baudrate": Num(50, 20_000_000, integer=True),
    "low_latency": Flag(),
    "dtr": Flag(),
    "reset_wait_s": Num(0, 30),
    "write_timeout_s": Num(0.001, 60),
    "serial_number": Text(256, non_empty=True),
    "vid": Num(0, 0xFFFF, integer=True, base=16),
    "pid": Num(0, 0xFFFF, integer=True, base=16),
}


def find_port_by_serial(serial_number: str, vid: int | None = None, pid: int | None = None) -> str:
    """Device path of the serial port whose USB serial number is ``serial_number``.

    Raises
    ------
    DisconnectedError
        When no such port is plugged in.
    """
    for info in list_ports.comports():
        if info.serial_number != serial_number:
            continue
        if (vid is not None and info.vid != vid) or (pid is not None and info.pid != pid):
            continue
        return info.device
    raise DisconnectedError(
        f"no serial port with USB serial number {serial_number!r} is plugged in",
        hint="plug the device in; `vpigeon device list` shows the serial numbers present",
    )


class SerialTransport:
    """A :class:`~firmware_bridge.transports.Transport` over pyserial.

    Parameters
    ----------
    url : str
        See the module docstring.
    """

    def __init__(self, url: str):
        self.url = url
        params = parse_query(url, QUERY_RULES, open_keys=urlsplit(url).scheme in _PASS_THROUGH)
        self.baudrate = params.get("baudrate", DEFAULT_BAUDRATE)
        self.want_low_latency = params.get("low_latency", True)
        self.dtr = params.get("dtr")  # None: leave DTR as the driver sets it
        self.reset_wait_s = params.get("reset_wait_s", 0.0)
        self.write_timeout_s = params.get("write_timeout_s", 1.0)
        self.serial_number = params.get("serial_number")
        self._vid, self._pid = params.get("vid"), params.get("pid")
        #: True when the driver accepted low-latency mode on the last open
        self.low_latency = False
        self.port: str | None = None
        self._ser: serial.SerialBase | None = None
        self._timeout_s: float | None = None

    @property
    def is_open(self) -> bool:
        return self._ser is not None and self._ser.is_open

    def _resolve_port(self) -> str:
        split = urlsplit(self.url)
        if split.scheme in _PASS_THROUGH:
            return self.url
        if split.scheme == "serial":
            if self.serial_number:
                return find_port_by_serial(self.serial_number, self._vid, self._pid)
            if not split.path:
                raise TransportError(f"serial URL {self.url!r} names neither a path nor serial_number=",
                                     hint="write serial:///dev/ttyACM0 or serial://?serial_number=ABC")
            return split.path
        return self.url

    def open(self) -> None:
        if self.is_open:
            return
        self.port = self._resolve_port()
        try:
            ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0.05,
                                        write_timeout=self.write_timeout_s, do_not_open=True)
            if self.dtr is not None:
                ser.dtr = self.dtr
            ser.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DisconnectedError(f"cannot open {self.port!r} (from {self.url!r}): {exc}") from None
        self._ser, self._timeout_s = ser, 0.05
        self.low_latency = self._try_low_latency(ser)
        if self.reset_wait_s > 0:
            import time

            time.sleep(self.reset_wait_s)  # board reset on DTR (open time only, never in the loop)
            ser.reset_input_buffer()

    def _try_low_latency(self, ser: serial.SerialBase) -> bool:
        if not self.want_low_latency or not hasattr(ser, "set_low_latency_mode"):
            return False
        try:
            ser.set_low_latency_mode(True)
        except (OSError, ValueError, NotImplementedError, serial.SerialException):
            return False  # ptys and many drivers do not support it
        return True

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    def _port(self) -> serial.SerialBase:
        if self._ser is None:
            raise DisconnectedError(f"{self.url!r} is not open")
        return self._ser

    def write(self, data: bytes) -> None:
        ser = self._port()
        try:
            ser.write(data)
        except serial.SerialTimeoutException:
            raise DisconnectedError(f"write to {self.port!r} timed out after {self.write_timeout_s} s "
                                    "(device not draining)") from None
        except (serial.SerialException, OSError) as exc:
            raise DisconnectedError(f"write to {self.port!r} failed: {exc}") from None

    def write_nowait(self, data) -> int:
        """Write what the OS takes now; return the bytes written (0: its buffer is full). Never waits.

        Ports and ptys: one ``os.write`` on pyserial's descriptor (opened
        ``O_NONBLOCK``; ``EAGAIN`` -> 0); ``socket://``: one ``send`` with
        ``MSG_DONTWAIT``; other pyserial handlers (``loop://``, ``rfc2217://``):
        their own ``write``, bounded by ``write_timeout_s``. Raises DisconnectedError.
        """
        ser = self._port()
        fd = getattr(ser, "fd", None)
        try:
            if fd is not None:
                return os.write(fd, data)
            sock = getattr(ser, "_socket", None)
            if sock is not None:
                return sock.send(data, socket.MSG_DONTWAIT)
            ser.write(data)
            return len(data)
        except (BlockingIOError, serial.SerialTimeoutException):
            return 0
        except (serial.SerialException, OSError) as exc:
            raise DisconnectedError(f"write to {self.port!r} failed: {exc}") from None

    def read(self, timeout_s: float, max_bytes: int = 4096) -> bytes:
        ser = self._port()
        try:
            if timeout_s != self._timeout_s:
                ser.timeout = timeout_s
                self._timeout_s = timeout_s
            data = ser.read(1)
            while data and len(data) < max_bytes:
                waiting = ser.in_waiting
                if not waiting:
                    break
                data += ser.read(min(waiting, max_bytes - len(data)))
            return data
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            # TypeError/AttributeError: pyserial's handlers after the peer vanished mid-call
            raise DisconnectedError(f"read from {self.port!r} failed: {exc}") from None
