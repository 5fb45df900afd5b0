"""usb:// against a fake ``usb.backend.IBackend``: pyusb's real core on top of a backend written here.

The fake backend serves FakeUsbDevice objects whose bulk endpoints carry the
bytes of a simulated sync device (``SimTransport``), so the same protocol
runs end to end: enumeration, descriptors (incl. string descriptors through
control transfers), kernel-driver detach, claim, bulk read/write, timeouts,
the device vanishing, re-enumeration under a new address, and a USB reset of
a wedged device.
"""

from __future__ import annotations

import time

import pytest
import usb.core

from firmware_bridge import messages as m
from firmware_bridge.codec import FrameDecoder
from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus
from firmware_bridge.transports import DisconnectedError, TransportError, open_transport
from firmware_bridge.transports.usb_bulk import parse_usb_url
from helpers.bridge import LENIENT, PID, VID, FakeBackend, FakeUsbDevice, accounted, endpoint

def read_one(tr, timeout_s: float = 3.0):
    """The first message other than a HEARTBEAT (a device sends one right after boot)."""
    dec = FrameDecoder(synced=True)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for p in dec.feed(tr.read(0.05)):
            msg = m.decode_payload(p).message
            if not isinstance(msg, m.Heartbeat):
                return msg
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
    tr.read(0.05)  # the boot HEARTBEAT
    assert tr.read(0.01) == b""
    tr.close()


def test_missing_device_and_missing_endpoints():
    tr = open_transport("usb://16c0:05dc/ZZZ", backend=FakeBackend(FakeUsbDevice("AAA", 4)))
    with pytest.raises(DisconnectedError, match="ZZZ"):
        tr.open()
    only_in = FakeUsbDevice("AAA", 4, endpoints=[endpoint(0x81)])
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


def test_sync_client_reconnects_to_the_replugged_device_by_serial():
    first = FakeUsbDevice("SER1", 4)
    other = FakeUsbDevice("OTHER", 6)
    backend = FakeBackend(other, first)
    client = SyncClient("usb://16c0:05dc/SER1", backend=backend, **LENIENT).open()
    try:
        for i in range(10):
            client.send_pulse(i)
            time.sleep(0.003)  # the device holds 1 active + 4 queued 1 ms pulses
        assert _wait(lambda: client.counters()["acked"] == 10)
        first.present = False  # unplug
        not_sent = set()
        for i in range(10, 20):
            if client.send_pulse(i) is not PulseStatus.SENT:
                not_sent.add(i)  # the link is down: not sent, and the loop knows it now
            time.sleep(0.005)
        assert _wait(lambda: client.link.counters.disconnects == 1)
        backend.devices.append(FakeUsbDevice("SER1", 9))  # replugged: re-enumerated at a new address
        assert _wait(lambda: client.connected and client.link.counters.reconnects == 1)
        for i in range(20, 30):
            if client.send_pulse(i) is not PulseStatus.SENT:
                not_sent.add(i)
            time.sleep(0.003)
        assert _wait(lambda: accounted(client) == 30)
        acked = {a.frame_id for a in client.drain_acks()}
        missing = {p.frame_id for p in client.drain_missing()}
        assert set(range(10)) | set(range(25, 30)) <= acked
        assert acked | missing | not_sent == set(range(30)) and not acked & missing and not acked & not_sent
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
