"""Byte transports to the sync device, chosen by URL.

=================================================  ==========================================
URL                                                transport
=================================================  ==========================================
``serial:///dev/ttyACM0?baudrate=500000``          :class:`~.serial_port.SerialTransport`
``serial://?serial_number=ABC123``                 the same, port found by USB serial number
``/dev/pts/7``, ``/dev/serial/by-id/usb-...``      the same (plain device or pty path)
``loop://``, ``socket://host:port``                pyserial's URL handlers, same class
``usb://16c0:05dc/ABC123?interface=0``             :class:`~.usb_bulk.UsbTransport` (pyusb)
``sim://?latency_us=500&drop=0.01``                :class:`~.sim.SimTransport` (virtual device)
=================================================  ==========================================

Every transport implements :class:`Transport`. ``read`` and ``write`` raise
:class:`DisconnectedError` when the device has gone away; the caller closes
the transport and calls ``open`` again until the device is back (each
transport finds its device again by the identity in its URL).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable
from urllib.parse import parse_qsl, urlsplit

from vpigeon.errors import DeviceError
from vpigeon.values import Invalid, shown


class TransportError(DeviceError):
    """A transport could not be opened or used (names the URL)."""


class DisconnectedError(TransportError):
    """The device went away (unplugged, port closed, USB error); reopen to resume."""

    default_hint = "re-plug the device; the host reconnects by itself when it is back"


@runtime_checkable
class Transport(Protocol):
    """A byte pipe to one device."""

    url: str

    @property
    def is_open(self) -> bool: ...

    def open(self) -> None:
        """Connect (find the device by the URL's identity); raises TransportError."""
        ...

    def close(self) -> None:
        """Disconnect; idempotent, never raises."""
        ...

    def write(self, data: bytes) -> None:
        """Send all of ``data``; raises DisconnectedError when the device is gone."""
        ...

    def write_nowait(self, data) -> int:
        """Write what the OS takes *now* without waiting; return the bytes written (0: buffer full).

        The real-time pulse path (:meth:`firmware_bridge.hostlink.Link.write_pulse`);
        raises DisconnectedError when the device is gone.
        """
        ...

    def read(self, timeout_s: float, max_bytes: int = 4096) -> bytes:
        """Wait up to ``timeout_s`` for bytes; return 1..max_bytes bytes, or b'' on timeout."""
        ...


def query_params(url: str) -> dict[str, str]:
    """The ``?key=value&...`` part of ``url`` as a dict (last value wins)."""
    return dict(parse_qsl(urlsplit(url).query, keep_blank_values=True))


def parse_query(url: str, rules: dict[str, Any], open_keys: bool = False) -> dict[str, Any]:
    """The query of ``url`` checked: ``{key: value}`` converted by ``rules[key].parse``.

    Parameters
    ----------
    rules : dict
        Key -> a :mod:`vpigeon.values` rule.
    open_keys : bool
        Pass keys without a rule through as strings (URL handlers with their
        own options, e.g. pyserial's ``socket://``); otherwise they are refused.

    Raises
    ------
    TransportError
        Naming the parameter, its value and what it must be.
    """
    out: dict[str, Any] = {}
    for key, text in query_params(url).items():
        rule = rules.get(key)
        if rule is None:
            if open_keys:
                out[key] = text
                continue
            raise TransportError(f"unknown parameter {key!r} in {url!r}",
                                 hint=f"known parameters: {', '.join(rules)}")
        try:
            out[key] = rule.parse(text)
        except Invalid as exc:
            raise TransportError(f"parameter {key} in {url!r} must be {exc}, got {shown(text)}",
                                 hint=f"fix {key}= in the device URL (sync.url)") from None
    return out


def open_transport(url: str, **kwargs) -> Transport:
    """Make (but do not open) the transport for ``url``.

    ``kwargs`` go to the transport class (e.g. ``backend=`` for usb://,
    ``clock=`` for sim://).
    """
    scheme = urlsplit(url).scheme
    if scheme == "sim":
        from firmware_bridge.transports.sim import SimTransport

        return SimTransport(url, **kwargs)
    if scheme == "usb":
        from firmware_bridge.transports.usb_bulk import UsbTransport

        return UsbTransport(url, **kwargs)
    if scheme in ("serial", "loop", "socket", "rfc2217", "spy", "") or url.startswith("/"):
        from firmware_bridge.transports.serial_port import SerialTransport

        return SerialTransport(url, **kwargs)
    raise TransportError(
        f"unknown transport URL scheme {scheme!r} in {url!r}",
        hint="use serial:///dev/..., a /dev path, loop://, socket://host:port, usb://VID:PID[/SERIAL] or sim://",
    )
