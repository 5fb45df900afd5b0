"""``usb://VID:PID[/SERIAL]``: bulk transfers through pyusb.

For a device with a vendor-specific (or CDC data) interface that has one bulk
IN and one bulk OUT endpoint. The device is found by vendor/product id and,
when given, its USB serial number, on every ``open``, so it is found again
after a replug wherever it re-enumerates. :meth:`UsbTransport.reset` issues a
USB port reset for a wedged device (the client calls it when the device is
present but does not answer).

Query keys: ``interface`` (default 0), ``write_timeout_ms`` (default 1000);
a bad or unknown one is a :class:`~firmware_bridge.transports.TransportError`
naming it.
A ``backend=`` keyword argument selects the pyusb backend (default: pyusb's
own choice, libusb1 where installed).
"""

from __future__ import annotations

import errno
import re
import usb.core
import usb.util

from firmware_bridge.transports import DisconnectedError, TransportError, parse_query
from vpigeon.values import Num

#: timeout of :meth:`UsbTransport.write_nowait`, ms
NOWAIT_TIMEOUT_MS = 1
#: the URL query keys and what each must be
QUERY_RULES = {"interface": Num(0, 255, integer=True), "write_timeout_ms": Num(1, 60_000, integer=True)}
_URL_RE = re.compile(r"^usb://(?P<vid>[0-9a-fA-F]{1,4}):(?P<pid>[0-9a-fA-F]{1,4})(?:/(?P<serial>[^?]+))?")


def parse_usb_url(url: str) -> tuple[int, int, str | None]:
    """``(vid, pid, serial or None)`` of a ``usb://`` URL; raises TransportError."""
    match = _URL_RE.match(url)
    if not match:
        raise TransportError(f"bad usb URL {url!r}",
                             hint="write usb://VID:PID or usb://VID:PID/SERIAL in hex, e.g. usb://16c0:05dc/A1B2")
    return int(match["vid"], 16), int(match["pid"], 16), match["serial"]


def _serial_of(dev) -> str | None:
    try:
        return dev.serial_number
    except (usb.core.USBError, ValueError, NotImplementedError):
        return None  # no permission or no string descriptors


def _is_bulk(ep, direction: int) -> bool:
    return (usb.util.endpoint_type(ep.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK
            and usb.util.endpoint_direction(ep.bEndpointAddress) == direction)


class UsbTransport:
    """A :class:`~firmware_bridge.transports.Transport` over USB bulk endpoints."""

    def __init__(self, url: str, backend=None):
        self.url = url
        self.vid, self.pid, self.serial = parse_usb_url(url)
        params = parse_query(url, QUERY_RULES)
        self.interface = params.get("interface", 0)
        self.write_timeout_ms = params.get("write_timeout_ms", 1000)
        self.backend = backend
        self._dev = None
        self._ep_in = self._ep_out = None

    @property
    def is_open(self) -> bool:
        return self._dev is not None

    def find(self):
        """The matching pyusb device, or raise DisconnectedError when none is plugged in."""
        try:
            devices = list(usb.core.find(find_all=True, idVendor=self.vid, idProduct=self.pid, backend=self.backend))
        except usb.core.NoBackendError:
            raise TransportError(f"{self.url}: pyusb found no USB backend",
                                 hint="install libusb-1.0 (apt-get install libusb-1.0-0)") from None
        for dev in devices:
            if self.serial is None or _serial_of(dev) == self.serial:
                return dev
        raise DisconnectedError(f"no USB device {self.vid:04x}:{self.pid:04x}"
                                + (f" with serial {self.serial!r}" if self.serial else "") + " is plugged in")

    def open(self) -> None:
        if self._dev is not None:
            return
        dev = self.find()
        try:
            self._detach_kernel_driver(dev)
            try:
                cfg = dev.get_active_configuration()
            except usb.core.USBError:
                dev.set_configuration()
                cfg = dev.get_active_configuration()
            intf = cfg[(self.interface, 0)]
            self._ep_out = usb.util.find_descriptor(intf, custom_match=lambda e: _is_bulk(e, usb.util.ENDPOINT_OUT))
            self._ep_in = usb.util.find_descriptor(intf, custom_match=lambda e: _is_bulk(e, usb.util.ENDPOINT_IN))
            if self._ep_in is None or self._ep_out is None:
                raise TransportError(f"{self.url}: interface {self.interface} has no bulk IN and OUT endpoint pair",
                                     hint="give the data interface with ?interface=N")
            usb.util.claim_interface(dev, self.interface)
        except (usb.core.USBError, IndexError) as exc:
            usb.util.dispose_resources(dev)
            raise DisconnectedError(f"{self.url}: cannot open the USB device: {exc}") from None
        self._dev = dev

    def _detach_kernel_driver(self, dev) -> None:
        try:
            if dev.is_kernel_driver_active(self.interface):
                dev.detach_kernel_driver(self.interface)
        except NotImplementedError:
            pass

    def close(self) -> None:
        dev, self._dev = self._dev, None
        if dev is None:
            return
        try:
            usb.util.release_interface(dev, self.interface)
        except usb.core.USBError:
            pass
        usb.util.dispose_resources(dev)

    def reset(self) -> None:
        """USB port reset of the device (found again if needed); the next ``open`` starts afresh."""
        dev = self._dev or self.find()
        self.close()
        try:
            dev.reset()
        except usb.core.USBError as exc:
            raise DisconnectedError(f"{self.url}: USB reset failed: {exc}") from None
        finally:
            usb.util.dispose_resources(dev)

    def _lost(self, what: str, exc: usb.core.USBError) -> DisconnectedError:
        gone = exc.errno in (errno.ENODEV, errno.EIO, errno.EPIPE, errno.ENOENT) or exc.backend_error_code == -4
        return DisconnectedError(f"{self.url}: {what} failed ({'device gone' if gone else 'USB error'}): {exc}")

    def write(self, data: bytes) -> None:
        if self._dev is None:
            raise DisconnectedError(f"{self.url} is not open")
        try:
            self._dev.write(self._ep_out.bEndpointAddress, data, self.write_timeout_ms)
        except usb.core.USBTimeoutError:
            raise DisconnectedError(f"{self.url}: bulk write timed out after {self.write_timeout_ms} ms") from None
        except usb.core.USBError as exc:
            raise self._lost("bulk write", exc) from None

    def write_nowait(self, data) -> int:
        """One bulk OUT transfer with a 1 ms timeout (pyusb's shortest; 0 means wait forever).

        Returns the bytes written, 0 when the device did not take them in time (a
        PULSE frame fits one packet, so it goes whole or not at all). Raises DisconnectedError.
        """
        if self._dev is None:
            raise DisconnectedError(f"{self.url} is not open")
        try:
            return self._dev.write(self._ep_out.bEndpointAddress, data, NOWAIT_TIMEOUT_MS)
        except usb.core.USBTimeoutError:
            return 0
        except usb.core.USBError as exc:
            raise self._lost("bulk write", exc) from None

    def read(self, timeout_s: float, max_bytes: int = 4096) -> bytes:
        if self._dev is None:
            raise DisconnectedError(f"{self.url} is not open")
        packet = self._ep_in.wMaxPacketSize
        size = max(packet, max_bytes - max_bytes % packet)
        try:
            data = self._dev.read(self._ep_in.bEndpointAddress, size, max(1, int(timeout_s * 1000)))
        except usb.core.USBTimeoutError:
            return b""
        except usb.core.USBError as exc:
            raise self._lost("bulk read", exc) from None
        return bytes(data)
