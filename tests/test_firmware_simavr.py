"""Firmware in the loop: the real AVR ELF running in simavr (issue 5, item 4c).

``vpigeon-simavr`` loads ``build/avr/vpigeon-fw.elf``, bridges the simulated
UART to a pty and logs every change of the sync pin (PB1/OC1A) with its
simulated cycle count. These tests talk to it with pyserial and the protocol
codec of ``firmware_bridge`` and check the pin against the replies:

- PULSE drives the pin active for the configured width, in simulated cycles;
- ACK timestamps agree with the pin edges;
- PING/PONG clock sync converges (ClockSync over real round trips);
- input capture timestamps photodiode edges; STOP cuts a pulse short;
- garbage and corrupt frames are counted and the receiver resyncs.

Simulated time is paced to host time, and on a loaded machine it lags and
catches up. So nothing here waits a fixed host time for the simulation: each
step polls (with a generous deadline) until the edges or replies it needs are
there, and what is checked is in simulated cycles. Figures that depend on the
host keeping up (round trips, clock-sync uncertainty) are `vpigeon bench timing`.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest
import serial

from conftest import require, require_program
from firmware_bridge import messages as m
from firmware_bridge.clocksync import ClockSync, PingSample
from firmware_bridge.codec import FrameDecoder

pytestmark = pytest.mark.timing_sensitive

FW_DIR = Path(__file__).resolve().parents[1] / "firmware_bridge" / "firmware"
SIMAVR = FW_DIR / "build" / "vpigeon-simavr"
CPU_HZ = 16_000_000
CYCLES_PER_US = CPU_HZ // 1_000_000
# On the chip an output-compare edge is exact to the cycle. simavr runs due timer
# events after the instruction in flight completes, and the harness stamps the pin
# change with that cycle, so a simulated edge can lag by up to one instruction
# (at most 4 cycles on the ATmega328P, e.g. CALL/RET or interrupt entry). Which
# instruction is in flight depends on when host bytes arrive, so it varies by run.
EDGE_JITTER_CYCLES = 4


@pytest.fixture(scope="module")
def simavr_binary() -> Path:
    require_program("make", "apt-get install make")
    require_program("avr-gcc", "apt-get install gcc-avr avr-libc binutils-avr")
    require("simavr headers (libsimavr-dev)", Path("/usr/include/simavr/sim_avr.h").exists(),
            "apt-get install libsimavr-dev libelf-dev")
    require("a C compiler (cc)", shutil.which("cc") is not None, "apt-get install gcc")
    build = subprocess.run(["make", "-s", "-C", str(FW_DIR), "simavr"], capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    return SIMAVR


class SimAvrDevice:
    """A running vpigeon-simavr and a raw protocol link to it over its pty."""

    def __init__(self, binary: Path, tmp: Path, *args: str):
        self.edges_path = tmp / "edges.csv"
        self.proc = subprocess.Popen([str(binary), "--edges", str(self.edges_path), *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/"), self.proc.stderr.read()
        self.port = serial.Serial(self.path, baudrate=500000, timeout=0.01)
        self.decoder = FrameDecoder(synced=False)
        self.seq = 0
        self.received: list[tuple[int, object]] = []  # (host ns, message)

    def send(self, message, raw_prefix: bytes = b"") -> int:
        """Write one message (after optional raw bytes); returns the host ns of the write."""
        data = raw_prefix + m.encode(message, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        t = time.monotonic_ns()
        self.port.write(data)
        return t

    def poll(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            data = self.port.read(max(1, self.port.in_waiting))
            now = time.monotonic_ns()
            for payload in self.decoder.feed(data):
                self.received.append((now, m.decode_payload(payload).message))

    def wait_for(self, kind: type, count: int = 1, timeout: float = 20.0) -> list:
        end = time.monotonic() + timeout
        while time.monotonic() < end and len(self.of(kind)) < count:
            self.poll(0.02)
        return self.of(kind)

    def of(self, kind: type) -> list:
        return [msg for _, msg in self.received if isinstance(msg, kind)]

    def hello(self) -> m.Info:
        for _ in range(30):
            self.send(m.Hello(), raw_prefix=b"\x00")
            if self.wait_for(m.Info, timeout=0.1):
                return self.of(m.Info)[0]
        raise AssertionError("no INFO from the simulated device")

    def edges(self) -> list[tuple[int, int]]:
        """(cycle, level) for every change of the sync pin."""
        rows = [line.split(",") for line in self.edges_path.read_text().split()]
        # a line simavr is still writing is left for the next read
        return [(int(r[0]), int(r[1])) for r in rows if len(r) == 2 and r[0] and r[1] in ("0", "1")]

    def wait_edges(self, n: int, timeout: float = 20.0) -> list[tuple[int, int]]:
        """Poll (and read replies) until the pin log holds at least ``n`` edges; return them."""
        end = time.monotonic() + timeout
        while len(self.edges()) < n and time.monotonic() < end:
            self.poll(0.02)
        return self.edges()

    def stop(self) -> int:
        self.port.close()
        if self.proc.poll() is None:
            self.proc.terminate()
        return self.proc.wait(10)


@pytest.fixture
def device(simavr_binary, tmp_path):
    dev = SimAvrDevice(simavr_binary, tmp_path, "--photodiode-latency-us", "6000")
    yield dev
    dev.stop()


def _configure(dev: SimAvrDevice, **fields) -> None:
    cfg = m.Config(**{"heartbeat_ms": 0, "host_timeout_ms": 0, **fields})
    dev.send(cfg)
    acks = dev.wait_for(m.ConfigAck)
    assert acks and acks[-1].pulse_width_us == cfg.pulse_width_us


def test_info_reports_the_avr(device):
    info = device.hello()
    assert (info.proto_version, info.cpu_hz, info.timestamp_hz) == (1, CPU_HZ, 1_000_000)


def test_pulse_width_in_cycles_and_ack_times_match_edges(device):
    device.hello()
    _configure(device, pulse_width_us=1000)
    widths = [10, 100, 1000, 0, 5000, 20000, 45000]  # 0 = the configured 1000 us
    for i, w in enumerate(widths):
        device.send(m.Pulse(i, w))
        device.wait_for(m.AckMask, count=i + 1)
        device.wait_edges(2 * (i + 1))  # this pulse is over before the next is sent
    acks = device.of(m.AckMask)
    assert [a.frame_id for a in acks] == list(range(len(widths)))
    edges = device.wait_edges(2 * len(widths))
    rises = [c for c, level in edges if level == 1]
    falls = [c for c, level in edges if level == 0]
    assert len(rises) == len(falls) == len(widths), edges
    for w, r, f in zip(widths, rises, falls):
        expected = (w or 1000) * CYCLES_PER_US
        assert abs((f - r) - expected) <= EDGE_JITTER_CYCLES, (w, f - r)  # output compare
    # device µs of each leading edge = ACK.t_us + a constant (the timer's start)
    offsets = [r / CYCLES_PER_US - a.t_us for r, a in zip(rises, acks)]
    assert max(offsets) - min(offsets) <= 1.0, offsets


def test_queued_pulses_start_10us_after_the_previous(device):
    device.hello()
    _configure(device, pulse_width_us=5000)  # longer than a PULSE takes on the wire: they queue
    for i in range(6):
        device.send(m.Pulse(100 + i, 0))
    device.wait_for(m.Error)
    rises = [c for c, level in device.wait_edges(10) if level == 1]
    device.wait_for(m.AckMask, count=5)
    everything, errors = device.of(m.AckMask), device.of(m.Error)
    acks = [a for k, a in enumerate(everything) if a not in everything[:k]]
    # 0.3.1: the BUSY is followed by the latest ACK_MASK again (frame 100's, if its edge came first)
    assert len(everything) - len(acks) <= 1 and all(a == acks[0] for a in everything if everything.count(a) > 1)
    assert [a.frame_id for a in acks] == list(range(100, 105))
    assert errors and errors[0].code == m.ErrorCode.BUSY
    assert [b.t_us - a.t_us for a, b in zip(acks, acks[1:])] == [5010] * 4
    # the ACK times above are exact; a simulated edge lags by up to one instruction (EDGE_JITTER_CYCLES)
    assert [b - a for a, b in zip(rises, rises[1:])] == pytest.approx([5010 * CYCLES_PER_US] * 4, abs=EDGE_JITTER_CYCLES)


def test_photodiode_input_capture_and_stop(device):
    device.hello()
    _configure(device, pulse_width_us=1000)
    for i in range(4):
        device.send(m.Pulse(i, 0))
        device.wait_for(m.AckMask, count=i + 1)
        device.wait_edges(2 * (i + 1))
    pds = device.wait_for(m.Photodiode, count=4)
    acks = device.of(m.AckMask)
    assert [p.edge for p in pds[:4]] == [1, 0, 1, 0]  # the simulated patch toggles per frame
    assert [p.count for p in pds[:4]] == [1, 2, 3, 4]
    assert [p.t_us - a.t_us for p, a in zip(pds, acks)] == pytest.approx([6000] * 4, abs=1)
    # PULSE, five PINGs (1 ms of wire time at 500 kbaud) and STOP in one write: the STOP reaches
    # the firmware about 1.2 ms of simulated time after the PULSE, however late the host is
    burst = m.encode(m.Pulse(99, 50000), device.seq)
    for token in range(5):
        burst += m.encode(m.Ping(token), (device.seq + 1 + token) & 0xFF)
    device.seq = (device.seq + 6) & 0xFF
    device.send(m.Stop(), raw_prefix=burst)
    device.wait_for(m.AckMask, count=5)
    stopped = device.wait_for(m.Stopped)
    rise, fall = [c for c, _ in device.wait_edges(10)][-2:]
    assert (fall - rise) < 45000 * CYCLES_PER_US  # cut short, not the full 50 ms
    lead_us = device.of(m.AckMask)[-1].t_us
    assert 0 <= stopped[0].t_us - lead_us < 5000
    assert device.edges()[-1][1] == 0


def test_corrupt_input_is_counted_and_the_receiver_resyncs(device):
    device.hello()
    _configure(device, heartbeat_ms=200)
    good = m.encode(m.Ping(7), 0)
    corrupt = bytearray(good)
    corrupt[3] ^= 0x10
    device.port.write(b"\x55\xaa\x13" * 50 + b"\x00")  # 150 bytes of garbage: one overrun frame
    device.port.write(bytes(corrupt))                   # CRC error
    device.port.write(good[:5] + b"\x00")               # truncated
    device.send(m.Ping(0xC0FFEE))
    pongs = device.wait_for(m.Pong)
    assert pongs and pongs[0].token == 0xC0FFEE
    heartbeats = device.wait_for(m.Heartbeat, count=2)
    assert heartbeats[-1].rx_errors == 3
    assert heartbeats[-1].status & m.STATUS_RX_OVERRUN


def ping_samples(device, n: int) -> list[PingSample]:
    """``n`` PING/PONG exchanges, one at a time: host send/receive ns, the firmware's own stamps."""
    samples = []
    for token in range(n):
        h0 = device.send(m.Ping(token))
        end = time.monotonic() + 20.0
        pong = None
        while pong is None and time.monotonic() < end:
            data = device.port.read(max(1, device.port.in_waiting))  # returns at the first byte
            h3 = time.monotonic_ns()
            for payload in device.decoder.feed(data):
                msg = m.decode_payload(payload).message
                if isinstance(msg, m.Pong) and msg.token == token:
                    pong = msg
        assert pong is not None, f"no PONG for token {token}"
        samples.append(PingSample(h0, pong.t_rx_us, pong.t_tx_us, h3))
        time.sleep(0.03)
    return samples


def test_ping_pong_clock_sync_converges(device):
    """The firmware's PONG stamps feed a ClockSync that converges. How tight it gets
    (min RTT, uncertainty < 5 ms, drift, PONGs inside their round trips) depends on the host
    keeping the simulation paced: `vpigeon bench timing` measures that."""
    device.hello()
    _configure(device)
    sync = ClockSync(window=64, best_fraction=0.5, min_span_us=1_000_000)
    samples = ping_samples(device, 60)
    for sample in samples:
        sync.add(sample)
    assert sync.ready and sync.n_samples == 60
    assert sync.min_rtt_ns > 0 and 0 < sync.uncertainty_ns < float("inf")
    # the firmware's own stamps, in simulated time: received before sent, increasing, a short turnaround
    assert all(s.t1_us <= s.t2_us for s in samples)
    assert all(a.t2_us < b.t1_us for a, b in zip(samples, samples[1:]))
    assert max(s.t2_us - s.t1_us for s in samples) < 1000
    # the fit maps device time forward in step with host time (the 30 ms gaps, >= 0 and finite)
    mapped = [sync.to_host_ns((s.t1_us + s.t2_us) // 2) for s in samples]
    assert all(b > a for a, b in zip(mapped, mapped[1:]))


def test_sync_client_drives_the_simulated_avr_at_120hz(simavr_binary, tmp_path):
    """The host library (SyncClient) against the real firmware: every frame ACKed,
    each ACK time the leading edge the timer made, in simulated cycles."""
    from firmware_bridge.host import SyncClient
    from helpers.bridge import LENIENT, accounted, run_frames, wait_for

    dev = SimAvrDevice(simavr_binary, tmp_path)
    dev.port.close()  # SyncClient opens the pty itself
    try:
        cfg = m.Config(pulse_width_us=2000, heartbeat_ms=250)
        # generous timeouts: on a loaded CI machine the simulation may lag real time
        with SyncClient(dev.path, config=cfg, ack_timeout_ms=5000, **LENIENT) as client:
            assert client.info.cpu_hz == CPU_HZ
            run_frames(client, 60)
            assert wait_for(lambda: accounted(client) == 60, timeout_s=60)
            assert wait_for(lambda: len(dev.edges()) >= 120, timeout_s=60)  # the last pulse is over
            acks = client.drain_acks()
            counters = client.counters()
        assert [a.frame_id for a in acks] == list(range(60)) and counters["acked"] == 60
        edges = dev.edges()
        rises = [c for c, level in edges if level == 1]
        falls = [c for c, level in edges if level == 0]
        assert len(rises) == 60 and edges[-1][1] == 0, _edges_against_acks(edges, acks)  # STOP: idle
        assert all(abs((f - r) - 2000 * CYCLES_PER_US) <= EDGE_JITTER_CYCLES for r, f in zip(rises, falls))
        offsets = [r / CYCLES_PER_US - a.device_us for r, a in zip(rises, acks)]
        assert max(offsets) - min(offsets) <= 1.0
    finally:
        dev.proc.terminate()
        dev.proc.wait(10)


def _edges_against_acks(edges: list, acks: list) -> str:
    """What to look at when the pin and the ACKs disagree: the shortest gaps, rises no ACK names."""
    gaps = sorted((b[0] - a[0], a, b) for a, b in zip(edges, edges[1:]))[:4]
    rises = [c / CYCLES_PER_US for c, level in edges if level == 1]
    acked_us = [a.device_us for a in acks]

    def named(offset: float) -> list:  # rises (cycle) that no ACK names, device clock = cycles - offset
        return [r * CYCLES_PER_US for r in rises
                if min((abs(r - offset - t) for t in acked_us), default=1e18) > 2.0]
    offsets = [r - t for r in rises[:3] for t in acked_us[:3]] or [0.0]
    stray = min((named(o) for o in offsets), key=len)
    return (f"{len(edges)} edges for {len(acks)} ACKs; shortest gaps (cycles, edge, next) {gaps}; "
            f"rises no ACK names (cycle) {stray[:8]}; last edges {edges[-4:]}")


def test_barcode_encodes_the_pulse_count(device):
    device.hello()
    _configure(device, pulse_width_us=500, barcode_interval_s=1, barcode_bit_ms=2)
    for i in range(5):  # 5 = 0b101
        device.send(m.Pulse(i, 0))
        device.wait_for(m.AckMask, count=i + 1)
    edges = device.wait_edges(10 + 6)[10:]  # after the 5 pulses: the barcode, 1 s after CONFIG
    bit = 2000 * CYCLES_PER_US
    t0 = edges[0][0]
    # start bit (2 bits), gap, bit 0 = 1, bit 1 = 0, bit 2 = 1, then zeros
    assert [level for _, level in edges] == [1, 0, 1, 0, 1, 0], [((c - t0) / bit, l) for c, l in edges]
    assert [(c - t0) / bit for c, _ in edges] == pytest.approx([0, 2, 3, 4, 5, 6], abs=1e-4)
