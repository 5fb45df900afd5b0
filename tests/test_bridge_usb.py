"""usb:// against a fake ``usb.backend.IBackend``: pyusb's real core on top of a backend written here.

The fake backend serves FakeUsbDevice objects whose bulk endpoints carry the
bytes of a simulated sync device (``SimTransport``), so the same protocol
runs end to end: enumeration, descriptors (incl. string descriptors through
control transfers), kernel-driver detach, claim, bulk read/write, timeouts,
the device vanishing, re-enumeration under a new address, and a USB reset of
a wedged device.
"""

from __future__ import annotations

import array
import errno
import time
from types import SimpleNamespace

import pytest
import usb.backend
import usb.core

from firmware_bridge import messages as m
from firmware_bridge.codec import FrameDecoder
from firmware_bridge.host import SyncClient
from firmware_bridge.transports import DisconnectedError, TransportError, open_transport
from firmware_bridge.transports.sim import SimTransport
from firmware_bridge.transports.usb_bulk import parse_usb_url

VID, PID = 0x16C0, 0x05DC


def _endpoint(address: int, attributes: int = 0x02) -> SimpleNamespace:
    return SimpleNamespace(bLength=7, bDescriptorType=5, bEndpointAddress=address, bmAttributes=attributes,
                           wMaxPacketSize=64, bInterval=0, bRefresh=0, bSynchAddress=0, extra_descriptors=[])


class FakeUsbDevice:
    """One enumerated USB device: descriptors, state, and a simulated sync device behind its endpoints."""

    def __init__(self, serial: str, address: int, sim_url: str = "sim://", endpoints=None):
        self.desc = SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0xFF, bDeviceSubClass=0, bDeviceProtocol=0,
            bMaxPacketSize0=64, idVendor=VID, idProduct=PID, bcdDevice=0x0100, iManufacturer=1, iProduct=2,
            iSerialNumber=3, bNumConfigurations=1, address=address, bus=1, port_number=address, port_numbers=(address,),
            speed=3)
        self.config = SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=32, bNumInterfaces=1,
                                      bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80, bMaxPower=50,
                                      extra_descriptors=[])
        self.endpoints = endpoints if endpoints is not None else [_endpoint(0x01), _endpoint(0x81)]
        self.interface = SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0,
                                         bNumEndpoints=len(self.endpoints), bInterfaceClass=0xFF,
                                         bInterfaceSubClass=0, bInterfaceProtocol=0, iInterface=0,
                                         extra_descriptors=[])
        self.strings = {1: "vpigeon", 2: "sync device", 3: serial}
        self.sim = SimTransport(sim_url)
        self.present, self.kernel_driver, self.wedged = True, True, False
        self.active_config, self.claimed, self.resets, self.opens = 0, set(), 0, 0


class FakeBackend(usb.backend.IBackend):
    def __init__(self, *devices: FakeUsbDevice):
        self.devices = list(devices)

    def _check(self, handle) -> FakeUsbDevice:
        if not handle.present:
            raise usb.core.USBError("No such device (it may have been disconnected)", -4, errno.ENODEV)
        return handle

    def enumerate_devices(self):
        return [d for d in self.devices if d.present]

    def get_device_descriptor(self, dev):
        return dev.desc

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(config)
        return dev.config

    def get_interface_descriptor(self, dev, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError((intf, alt))
        return dev.interface

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        return dev.endpoints[ep]

    def open_device(self, dev):
        self._check(dev)
        dev.opens += 1
        if not dev.sim.is_open:
            dev.sim.open()
        return dev  # the handle is the device itself

    def close_device(self, dev_handle):
        pass

    def set_configuration(self, dev_handle, config_value):
        self._check(dev_handle).active_config = config_value

    def get_configuration(self, dev_handle):
        return self._check(dev_handle).active_config

    def claim_interface(self, dev_handle, intf):
        self._check(dev_handle).claimed.add(intf)

    def release_interface(self, dev_handle, intf):
        dev_handle.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle, intf):
        return self._check(dev_handle).kernel_driver

    def detach_kernel_driver(self, dev_handle, intf):
        self._check(dev_handle).kernel_driver = False

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        dev = self._check(dev_handle)
        assert ep == 0x01 and intf == 0 and intf in dev.claimed
        if not dev.wedged:
            dev.sim.write(bytes(data))
        return len(data)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        dev = self._check(dev_handle)
        assert ep == 0x81 and intf in dev.claimed
        got = b"" if dev.wedged else dev.sim.read(timeout / 1000, len(buff))
        if not got:
            if dev.wedged:
                time.sleep(timeout / 1000)
            raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)
        buff[: len(got)] = array.array("B", got)
        return len(got)

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        dev = self._check(dev_handle)
        assert bmRequestType == 0x80 and bRequest == 6 and wValue >> 8 == 3  # GET_DESCRIPTOR(STRING)
        index = wValue & 0xFF
        if index == 0:
            payload = bytes((4, 3, 0x09, 0x04))  # LANGID en-US
        else:
            text = dev.strings[index].encode("utf-16-le")
            payload = bytes((2 + len(text), 3)) + text
        n = min(len(data), len(payload))
        data[:n] = array.array("B", payload[:n])
        return n

    def reset_device(self, dev_handle):
        dev = self._check(dev_handle)
        dev.resets += 1
        dev.wedged = False
        dev.sim.device.reboot(time.monotonic_ns())

    def clear_halt(self, dev_handle, ep):
        pass


def read_one(tr, timeout_s: float = 3.0):
    dec = FrameDecoder(synced=True)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for p in dec.feed(tr.read(0.05)):
            return m.decode_payload(p).message
    return None


def test_parse_usb_url():
    assert parse_usb_url("usb://16c0:05dc") == (0x16C0, 0x05DC, None)
    assert parse_usb_url("usb://16C0:5dc/AB-12?interface=1") == (0x16C0, 0x05DC, "AB-12")
    with pytest.raises(TransportError, match="bad usb URL"):
        parse_usb_url("usb://nope")


def test_enumeration_and_descriptors_through_pyusb_core():
    backend = FakeBackend(FakeUsbDevice("AAA", 4), FakeUsbDevice("BBB", 5))
    found = list(usb.core.find(find_all=True, idVendor=VID, idProduct=PID, backend=backend))
    assert [d.serial_number for d in found] == ["AAA", "BBB"]
    assert found[0].manufacturer == "vpigeon"
    intf = found[0][0][(0, 0)]
    assert sorted(e.bEndpointAddress for e in intf) == [0x01, 0x81]


def test_open_selects_by_serial_detaches_driver_and_claims():
    a, b = FakeUsbDevice("AAA", 4), FakeUsbDevice("BBB", 5)
    tr = open_transport("usb://16c0:05dc/BBB", backend=FakeBackend(a, b))
    tr.open()
    assert b.claimed == {0} and not b.kernel_driver and b.active_config == 1
    assert a.claimed == set()
    tr.write(b"\x00" + m.encode(m.Hello(), 0))
    assert isinstance(read_one(tr), m.Info)
    tr.close()
    assert b.claimed == set()


def test_read_timeout_returns_empty():
    tr = open_transport("usb://16c0:05dc", backend=FakeBackend(FakeUsbDevice("AAA", 4)))
    tr.open()
    assert tr.read(0.01) == b""
    tr.close()


def test_missing_device_and_missing_endpoints():
    tr = open_transport("usb://16c0:05dc/ZZZ", backend=FakeBackend(FakeUsbDevice("AAA", 4)))
    with pytest.raises(DisconnectedError, match="ZZZ"):
        tr.open()
    only_in = FakeUsbDevice("AAA", 4, endpoints=[_endpoint(0x81)])
    tr = open_transport("usb://16c0:05dc", backend=FakeBackend(only_in))
    with pytest.raises(TransportError, match="bulk IN and OUT"):
        tr.open()


def test_device_vanishing_mid_transfer():
    dev = FakeUsbDevice("AAA", 4)
    tr = open_transport("usb://16c0:05dc/AAA", backend=FakeBackend(dev))
    tr.open()
    dev.present = False
    with pytest.raises(DisconnectedError, match="device gone"):
        tr.read(0.01)
    with pytest.raises(DisconnectedError):
        tr.write(b"\x00")
    tr.close()
    with pytest.raises(DisconnectedError):
        tr.open()


def _wait(cond, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
    return cond()


def _accounted(client) -> int:
    c = client.counters()
    return c["acked"] + sum(v for k, v in c.items() if k.startswith("missing_"))


def test_sync_client_reconnects_to_the_replugged_device_by_serial():
    first = FakeUsbDevice("SER1", 4)
    other = FakeUsbDevice("OTHER", 6)
    backend = FakeBackend(other, first)
    client = SyncClient("usb://16c0:05dc/SER1", backend=backend, stale_ms=0).open()
    try:
        for i in range(10):
            client.send_pulse(i)
            time.sleep(0.003)  # the device holds 1 active + 4 queued 1 ms pulses
        assert _wait(lambda: client.acks.acked == 10)
        first.present = False  # unplug
        for i in range(10, 20):
            client.send_pulse(i)
            time.sleep(0.005)
        assert _wait(lambda: client.link.counters.disconnects == 1)
        backend.devices.append(FakeUsbDevice("SER1", 9))  # replugged: re-enumerated at a new address
        assert _wait(lambda: client.connected and client.link.counters.reconnects == 1)
        for i in range(20, 30):
            client.send_pulse(i)
            time.sleep(0.003)
        assert _wait(lambda: _accounted(client) == 30)
        acked = {a.frame_id for a in client.drain_acks()}
        missing = {p.frame_id for p in client.drain_missing()}
        assert set(range(10)) | set(range(25, 30)) <= acked
        assert acked | missing == set(range(30)) and not acked & missing
        assert other.claimed == set()  # never claimed the other device
    finally:
        client.close()


def test_wedged_device_is_reset_and_then_connects():
    dev = FakeUsbDevice("W", 4)
    dev.wedged = True
    client = SyncClient("usb://16c0:05dc/W", backend=FakeBackend(dev), connect_timeout_s=0.3)
    client.open(timeout_s=5)
    try:
        assert dev.resets >= 1 and client.link.counters.handshake_failures >= 1
        assert client.info is not None
    finally:
        client.close()
