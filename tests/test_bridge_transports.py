"""One transport suite, run over loop://, socket://, a pty, and sim:// (like pyserial's own suite)."""

from __future__ import annotations

import time

import pytest

from firmware_bridge import messages as m
from firmware_bridge.codec import FrameDecoder
from firmware_bridge.simserve import PtyDeviceServer, SocketDeviceServer
from firmware_bridge.transports import DisconnectedError, Transport, TransportError, open_transport
from vpigeon.errors import DeviceError

KINDS = ["loop", "socket", "pty", "sim"]


class Link:
    """A transport under test and its peer (``echo`` for loop://, else a simulated device)."""

    def __init__(self, kind: str):
        self.kind, self.server = kind, None
        if kind == "loop":
            url = "loop://"
        elif kind == "socket":
            self.server = SocketDeviceServer("sim://")
            url = self.server.url
        elif kind == "pty":
            self.server = PtyDeviceServer("sim://")
            url = self.server.path
        else:
            url = "sim://"
        self.transport = open_transport(url)
        self.echo = kind == "loop"

    def vanish(self) -> None:
        if self.kind == "sim":
            self.transport.unplug()
        else:
            self.server.close()

    def close(self) -> None:
        self.transport.close()
        if self.server is not None:
            self.server.close()


@pytest.fixture(params=KINDS)
def link(request):
    lk = Link(request.param)
    lk.transport.open()
    yield lk
    lk.close()


def read_messages(tr, n: int, timeout_s: float = 3.0) -> list:
    dec, out = FrameDecoder(synced=True), []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        for p in dec.feed(tr.read(0.05)):
            msg = m.decode_payload(p).message
            if not isinstance(msg, m.Heartbeat):
                out.append(msg)
    return out


def test_transport_implements_protocol(link):
    assert isinstance(link.transport, Transport)
    assert link.transport.is_open


def test_hello_is_answered(link):
    link.transport.write(b"\x00" + m.encode(m.Hello(), 0))
    (reply,) = read_messages(link.transport, 1)
    assert isinstance(reply, m.Hello if link.echo else m.Info)
    if not link.echo:
        assert reply.proto_version == m.PROTO_VERSION


def test_many_frames_arrive_in_order(link):
    wire = b"\x00" + b"".join(m.encode(m.Ping(1000 + i), i) for i in range(6))
    for i in range(0, len(wire), 7):  # split across writes at odd places
        link.transport.write(wire[i:i + 7])
    replies = read_messages(link.transport, 6)
    assert [r.token for r in replies] == [1000 + i for i in range(6)]
    assert all(isinstance(r, m.Ping if link.echo else m.Pong) for r in replies)


def _drain_boot_heartbeat(tr) -> None:
    for _ in range(20):  # a device sends one HEARTBEAT right after boot, then one a second
        if not tr.read(0.05):
            return


def test_read_times_out_with_empty_bytes(link):
    _drain_boot_heartbeat(link.transport)
    assert link.transport.read(0.02) == b""


def test_read_respects_max_bytes(link):
    link.transport.write(b"\x00" + m.encode(m.Hello(), 0))
    deadline, got = time.monotonic() + 3, b""
    while len(got) < 6 and time.monotonic() < deadline:
        chunk = link.transport.read(0.05, max_bytes=3)
        assert len(chunk) <= 3
        got += chunk
    assert len(got) >= 6


def test_open_is_idempotent_and_close_then_io_raises(link):
    link.transport.open()
    link.transport.close()
    link.transport.close()
    assert not link.transport.is_open
    with pytest.raises(DisconnectedError):
        link.transport.write(b"\x00")
    with pytest.raises(DisconnectedError):
        link.transport.read(0.01)


def test_reopen_works(link):
    link.transport.close()
    link.transport.open()
    link.transport.write(b"\x00" + m.encode(m.Hello(), 0))
    assert len(read_messages(link.transport, 1)) == 1


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "loop"])
def test_peer_vanishing_raises_disconnected(kind):
    lk = Link(kind)
    try:
        lk.transport.open()
        lk.vanish()
        with pytest.raises(DisconnectedError):
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline:
                lk.transport.read(0.05)
                lk.transport.write(m.encode(m.Hello(), 0))
    finally:
        lk.close()


def test_unknown_scheme_is_a_clear_error():
    with pytest.raises(TransportError, match="scheme"):
        open_transport("ftp://x")


def test_bad_sim_parameter_names_the_key():
    with pytest.raises(TransportError, match="latncy_us"):
        open_transport("sim://?latncy_us=3")


@pytest.mark.parametrize("url, param", [
    ("serial:///dev/x?baudrate=abc", "baudrate"),
    ("serial:///dev/x?baudrate=0", "baudrate"),
    ("serial:///dev/x?baudrate=9600.5", "baudrate"),
    ("serial:///dev/x?low_latency=yes", "low_latency"),
    ("serial:///dev/x?dtr=2", "dtr"),
    ("serial:///dev/x?reset_wait_s=nan", "reset_wait_s"),
    ("serial:///dev/x?reset_wait_s=-1", "reset_wait_s"),
    ("serial:///dev/x?write_timeout_s=inf", "write_timeout_s"),
    ("serial://?serial_number=A1&vid=zz", "vid"),
    ("serial://?serial_number=A1&pid=10000", "pid"),
    ("serial://?serial_number=", "serial_number"),
    ("serial:///dev/x?baudrte=9600", "baudrte"),
    ("/dev/pts/7?baudrate=fast", "baudrate"),
    ("loop://?baudrate=abc", "baudrate"),
    ("usb://16c0:05dc?interface=abc", "interface"),
    ("usb://16c0:05dc?interface=-1", "interface"),
    ("usb://16c0:05dc?write_timeout_ms=0", "write_timeout_ms"),
    ("usb://16c0:05dc?intrface=0", "intrface"),
])
def test_bad_url_parameters_are_device_errors_naming_the_parameter(url, param):
    with pytest.raises(TransportError) as err:  # a DeviceError: the CLI prints error/hint, exit 2
        open_transport(url)
    assert param in str(err.value) and err.value.hint
    assert isinstance(err.value, DeviceError)


def test_good_url_parameters_are_converted():
    tr = open_transport("serial://?serial_number=A1&vid=2341&pid=0043&baudrate=115200&dtr=0&low_latency=0"
                        "&reset_wait_s=1.5&write_timeout_s=0.25")
    assert (tr.serial_number, tr._vid, tr._pid, tr.baudrate) == ("A1", 0x2341, 0x43, 115200)
    assert (tr.dtr, tr.want_low_latency, tr.reset_wait_s, tr.write_timeout_s) == (False, False, 1.5, 0.25)
    usb = open_transport("usb://16c0:05dc/AB?interface=2&write_timeout_ms=50")
    assert (usb.interface, usb.write_timeout_ms, usb.serial) == (2, 50, "AB")


def test_serial_url_by_serial_number_not_present():
    tr = open_transport("serial://?serial_number=NO-SUCH-DEVICE-123")
    with pytest.raises(DisconnectedError, match="NO-SUCH-DEVICE-123"):
        tr.open()


def test_serial_url_path_form_opens_pty():
    with PtyDeviceServer("sim://") as srv:
        tr = open_transport(f"serial://{srv.path}?baudrate=500000")
        tr.open()
        try:
            assert tr.port == srv.path and tr.low_latency is False  # ptys refuse low-latency mode
            tr.write(b"\x00" + m.encode(m.Hello(), 0))
            assert isinstance(read_messages(tr, 1)[0], m.Info)
        finally:
            tr.close()
