"""A device that hangs, reboots, refuses late pulses, or is not there yet (issue 15, sync client).

Every pulse the device emitted must be one the client logged as ACKed, none
may start later than its deadline, every frame ends with exactly one outcome,
and each link change is an event naming the first frame it affected.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from types import SimpleNamespace

import pytest

from firmware_bridge import messages as m
from firmware_bridge.clocksync import ClockSync
from firmware_bridge.codec import FrameDecoder
from firmware_bridge.host import SyncClient
from firmware_bridge.linkevents import LinkCounters
from firmware_bridge.linkevents import LinkEventKind as K
from firmware_bridge.portwriter import PortWriter
from firmware_bridge.pulses import PulseLedger
from firmware_bridge.pulses import PulseStatus as S
from firmware_bridge.simserve import PtyDeviceServer
from firmware_bridge.transports.sim import SimTransport

from helpers.bridge import LENIENT, FwHost, accounted, build_fw_host, wait_for


class _Loop:
    """Pulses at 120 Hz from a thread, like the rig loop; ``sent[k] = (write ns, status)``."""

    def __init__(self, client, first: int = 0):
        self.client, self.k, self.sent = client, first, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1 / 120):
            self.sent[self.k] = (time.monotonic_ns(), self.client.send_pulse(self.k))
            self.k += 1

    def stop(self) -> dict:
        self._stop.set()
        self._thread.join(5)
        return self.sent


def _kinds(events) -> list:
    return [e.kind for e in events]


def _check_every_frame_once(client, sent: dict, drained=()) -> tuple[set, list]:
    """Each frame asked exactly one of: ACKed (``drained`` earlier or now), missing, not sent."""
    assert wait_for(lambda: client.counters()["pending_acks"] == 0, 5)
    acked = {a.frame_id for a in client.drain_acks()} | {a.frame_id for a in drained}
    missing = client.drain_missing()
    lost = {p.frame_id for p in missing}
    not_sent = {k for k, (_, st) in sent.items() if st is not S.SENT}
    assert not acked & lost and not (acked | lost) & not_sent and acked | lost | not_sent == set(sent)
    return acked, missing


def test_a_hung_device_is_timed_out_its_pulses_accounted_and_reconnected():
    tr = SimTransport("sim://?rx_queue_frames=256")
    client = SyncClient(tr).open()  # defaults: HEARTBEAT every 100 ms, liveness 300 ms, 4 ms deadline
    try:
        loop = _Loop(client)
        assert wait_for(lambda: client.counters()["acked"] >= 20)
        tr.hang(800)
        assert wait_for(lambda: client.counters()["link_timeouts"] == 1)
        assert wait_for(lambda: client.counters()["reconnects"] == 1)
        acked_then = client.counters()["acked"]
        assert wait_for(lambda: client.counters()["acked"] >= acked_then + 20)  # pulsing again
        sent = loop.stop()
        acked, missing = _check_every_frame_once(client, sent)
        events = client.drain_link_events()
    finally:
        client.close()
    assert _kinds(events) == [K.CONNECT, K.TIMEOUT, K.CONNECT]
    timeout, back = events[1], events[2]
    assert {p.status for p in missing} <= {S.LINK_TIMEOUT, S.NO_ACK, S.LATE}
    assert timeout.first_frame_id == min(p.frame_id for p in missing)  # the oldest unacknowledged pulse
    assert {st for _, st in sent.values()} <= {S.SENT, S.DISCONNECTED}
    assert back.first_frame_id == min(k for k in sent if k > timeout.first_frame_id and sent[k][1] is S.SENT
                                      and k in acked and k > max(p.frame_id for p in missing))
    # nothing emitted that is not logged as ACKed: the pulses held up by the hang were refused LATE after it
    assert {p.frame_id for p in tr.device.pin_log} <= acked and tr.device.pulses_late > 0


def test_a_device_that_reboots_with_the_port_open_is_configured_again():
    tr = SimTransport("sim://?latency_us=200")
    client = SyncClient(tr, **LENIENT).open()
    try:
        loop = _Loop(client)
        assert wait_for(lambda: client.counters()["acked"] >= 30)
        epoch = client.clock_sync.epoch
        before = client.drain_acks()
        tr.reboot()
        assert wait_for(lambda: client.counters()["reboots"] == 1)
        assert wait_for(lambda: client.link.up and tr.device.configured)
        acked_then = client.counters()["acked"]
        assert wait_for(lambda: client.counters()["acked"] >= acked_then + 20)
        sent = loop.stop()
        _check_every_frame_once(client, sent, before)
        events = client.drain_link_events()
        c = client.counters()
    finally:
        client.close()
    assert tr.device.boots == 2 and c["disconnects"] == 0  # the port stayed open
    assert client.clock_sync.epoch == epoch + 1
    assert _kinds(events) == [K.CONNECT, K.REBOOT, K.CONNECT]
    assert events[1].first_frame_id > before[-1].frame_id
    # ACKs from before the reboot were mapped with the old clock's fit, not the new one
    assert all(a.host_ns > 0 and abs(a.host_ns - a.rx_host_ns) < 50_000_000 for a in before)


def test_a_reboot_while_idle_is_seen_in_the_heartbeat_and_names_the_next_frame():
    tr = SimTransport("sim://")
    with SyncClient(tr, **LENIENT) as client:
        assert client.send_pulse(7) is S.SENT
        assert wait_for(lambda: client.counters()["acked"] == 1)
        tr.reboot()  # no pulse in flight: the first HEARTBEAT (status 0) tells
        assert wait_for(lambda: client.counters()["reboots"] == 1)
        events = client.drain_link_events()
        assert events[1].kind is K.REBOOT and events[1].first_frame_id == 8
        assert "not configured" in events[1].detail
        assert wait_for(lambda: client.send_pulse(8) is S.SENT)


def test_an_info_nobody_asked_for_is_a_reboot():
    tr = SimTransport("sim://")
    with SyncClient(tr, **LENIENT) as client:
        tr.inject(m.encode(m.Info(1, 0, 2, 0, 7, 0, 1_000_000), 200))
        assert wait_for(lambda: client.counters()["reboots"] == 1)
        assert "INFO" in client.drain_link_events()[1].detail


def test_a_pulse_that_cannot_start_by_its_deadline_is_refused_not_emitted_late():
    tr = SimTransport("sim://?slow_us=6000")  # the device takes 6 ms per message: past a 4 ms deadline
    with SyncClient(tr) as client:
        assert client.send_pulse(1) is S.SENT
        assert wait_for(lambda: client.counters()["missing_late"] == 1)
        assert client.drain_missing() == [(1, S.LATE)]
    assert not tr.device.pin_log and tr.device.pulses_late == 1


def test_the_deadline_counts_from_present_not_from_the_write():
    """A pulse written 10 ms after its frame was presented is past a 4 ms deadline however fast the link."""
    tr = SimTransport("sim://")
    with SyncClient(tr) as client:
        assert client.send_pulse(1, presented_ns=time.monotonic_ns() - 10_000_000) is S.SENT
        assert wait_for(lambda: client.counters()["missing_late"] == 1)
    assert not tr.device.pin_log and tr.device.pulses_late == 1


class _LosesAckMasks(SimTransport):
    """A cable that destroys the first ACK_MASK of each frame id in ``lose`` (a fake is the real class)."""

    lose: set = set()

    def _damage(self, data: bytes) -> bytes:
        data = super()._damage(data)
        if data.endswith(b"\x00") and data.count(0) == 1 and data[0] != 0:
            (payload,) = FrameDecoder(synced=True).feed(data)
            msg = m.decode_payload(payload).message
            if type(msg) is m.AckMask and msg.frame_id in self.lose:
                self.lose = self.lose - {msg.frame_id}
                return b""
        return data


def test_a_lost_ack_before_a_run_of_refusals_is_settled_by_the_repeat_after_a_heartbeat():
    """Frame 1 fires, its ACK_MASK is destroyed, every later pulse is refused LATE (no ACK_MASK): the
    device repeats its latest ACK_MASK after the next HEARTBEAT, so frame 1 still ends ACKED with its time."""
    tr = _LosesAckMasks("sim://")
    tr.lose = {1}
    with SyncClient(tr) as client:
        assert client.send_pulse(1) is S.SENT
        for k in range(2, 40):  # ~0.3 s of pulses 10 ms past their present: all refused
            client.send_pulse(k, presented_ns=time.monotonic_ns() - 10_000_000)
            time.sleep(1 / 120)
        assert wait_for(lambda: accounted(client) == 39)
        acks = client.drain_acks()
        c = client.counters()
    assert [a.frame_id for a in acks] == [1] and acks[0].device_us == tr.device.pin_log[0].start_us
    assert c["missing_late"] == 38 and c["missing_no_ack"] == 0
    assert c["ack_mask_repeats"] >= 1 and c["unexpected_acks"] == 0


def test_without_heartbeats_the_repeat_after_each_refusal_settles_a_lost_ack():
    """Firmware 0.3.1: each refusal is followed by the latest ACK_MASK again, so frame 1's lost ACK_MASK
    is settled by the first LATE after it, with no HEARTBEAT at all."""
    tr = _LosesAckMasks("sim://")
    tr.lose = {1}
    with SyncClient(tr, config=m.Config(heartbeat_ms=0)) as client:
        assert client.info.fw_patch >= 1
        assert client.send_pulse(1) is S.SENT
        for k in range(2, 6):
            client.send_pulse(k, presented_ns=time.monotonic_ns() - 10_000_000)  # refused LATE
        assert wait_for(lambda: accounted(client) == 5)
        acks = client.drain_acks()
        c = client.counters()
    assert [a.frame_id for a in acks] == [1] and acks[0].device_us == tr.device.pin_log[0].start_us
    assert c["missing_late"] == 4 and c["missing_no_ack"] == 0 and c["heartbeats"] == 0
    assert c["ack_mask_repeats"] >= 3 and c["unexpected_acks"] == 0


def test_a_pulse_whose_ack_a_hang_held_up_is_revised_when_the_device_comes_back():
    """Frame 5 fires, its ACK_MASK is lost, the device hangs 1 s: the host logs frame 5 link_timeout and
    reconnects; the device (not rebooted) repeats its latest ACK_MASK, so frame 5 is revised to ACKED."""
    tr = _LosesAckMasks("sim://")
    tr.lose = {5}
    with SyncClient(tr) as client:
        for k in range(5):
            assert client.send_pulse(k) is S.SENT
            assert wait_for(lambda: client.counters()["acked"] == k + 1)
        assert client.send_pulse(5) is S.SENT
        assert wait_for(lambda: 5 in {p.frame_id for p in tr.device.pin_log})
        tr.hang(1000)
        assert wait_for(lambda: client.counters()["missing_link_timeout"] == 1)
        assert wait_for(lambda: client.counters()["pulses_revised"] == 1, 10)
        acks = client.drain_acks()
        missing = client.drain_missing()
        c = client.counters()
    assert [a.frame_id for a in acks] == list(range(6)) and acks[5].device_us == tr.device.pin_log[5].start_us
    assert missing == [(5, S.LINK_TIMEOUT)]  # first resolved by the link loss, then revised by the ACK record
    assert c["missing_link_timeout"] == 0 and c["acked"] == 6 and c["reboots"] == 0 and c["unexpected_acks"] == 0


class _FixedClockSync(ClockSync):
    """Device µs = host ns // 1000, with a stated uncertainty."""

    def __init__(self, uncertainty_ns):
        super().__init__()
        self.fixed_uncertainty_ns = uncertainty_ns

    def to_device_us(self, host_ns):
        return host_ns // 1000

    def uncertainty_at_ns(self, device_us):
        return self.fixed_uncertainty_ns


class _Wire:
    def __init__(self):
        self.data = bytearray()

    def write_nowait(self, data):
        self.data += bytes(data)
        return len(data)


@pytest.mark.parametrize("uncertainty_ns, margin_us", [(300_000, 300), (300_001, 301), (3_999_000, 3999),
                                                     (1e9, 8000), (float("inf"), 8000)])
def test_the_deadline_gives_the_clock_mapping_its_uncertainty_and_past_the_budget_is_before_present(uncertainty_ns,
                                                                                                     margin_us):
    """An uncertainty larger than the 4 ms budget puts the deadline before present: the device refuses the
    pulse (LATE) rather than make an edge that may be late (a fresh connection's first exchange was slow)."""
    wire = _Wire()
    writer = PortWriter(wire, SimpleNamespace(now_ns=lambda: 7_000_000_000), _FixedClockSync(uncertainty_ns),
                        PulseLedger(), LinkCounters(), 10**9, max_pulse_delay_us=4000)
    writer.up = writer.deadlines = True
    assert writer.write_pulse(42, presented_ns=6_999_900_000) is S.SENT
    (frame,) = FrameDecoder(synced=True).feed(bytes(wire.data))
    msg = m.decode_payload(frame).message
    assert msg == m.PulseBy(42, 6_999_900 + 4000 - margin_us)


def test_busy_is_counted_as_busy_for_every_frame():
    tr = SimTransport("sim://")
    with SyncClient(tr, config=m.Config(pulse_width_us=20000), **LENIENT) as client:
        for i in range(8):  # 20 ms pulses at once: 1 active + 4 queued, the last 3 BUSY (none rate-limited)
            client.send_pulse(i)
        assert wait_for(lambda: accounted(client) == 8)
        assert client.drain_missing() == [(5, S.BUSY), (6, S.BUSY), (7, S.BUSY)]


def test_start_without_the_device_then_connect_when_it_appears(tmp_path):
    link = tmp_path / "usb-vpigeon_sync-if00"  # like /dev/serial/by-id: absent until plugged in
    client = SyncClient(f"serial://{link}", **LENIENT).open(wait=False)  # never fails start-up
    server = None
    try:
        assert [client.send_pulse(i) for i in range(3)] == [S.NO_DEVICE] * 3
        server = PtyDeviceServer("sim://")
        os.symlink(server.path, link)
        assert wait_for(lambda: client.connected, 10)
        assert wait_for(lambda: client.send_pulse(3) is S.SENT)
        assert wait_for(lambda: client.counters()["acked"] == 1)
        events = client.drain_link_events()
    finally:
        client.close()
        if server is not None:
            server.close()
    assert _kinds(events) == [K.CONNECT] and events[0].first_frame_id == 3
    assert client.counters()["pulses_no_device"] == 3


@pytest.fixture(scope="module")
def fw_host_binary():
    return build_fw_host()


def test_fw_host_hang_and_reboot_nothing_late_nothing_unlogged(fw_host_binary, tmp_path):
    """SIGSTOP the C host build (its pty stays open, pulses pile up in it), SIGCONT, then reset it."""
    dev = FwHost(fw_host_binary, tmp_path / "edges.csv", "--monotonic-clock")
    client = SyncClient(dev.path).open()  # default: 4 ms deadline, liveness 300 ms
    try:
        loop = _Loop(client)
        assert wait_for(lambda: client.counters()["acked"] >= 20)
        os.kill(dev.proc.pid, signal.SIGSTOP)
        try:
            assert wait_for(lambda: client.counters()["link_timeouts"] == 1)
        finally:
            os.kill(dev.proc.pid, signal.SIGCONT)  # the stale PULSE_BYs in the pty are now past their deadline
        assert wait_for(lambda: client.counters()["reconnects"] == 1, 10)
        os.kill(dev.proc.pid, signal.SIGUSR1)  # reset button
        assert wait_for(lambda: client.counters()["reboots"] == 1, 10)
        assert wait_for(lambda: client.link.up, 10)
        acked_then = client.counters()["acked"]
        assert wait_for(lambda: client.counters()["acked"] >= acked_then + 20, 10)
        sent = loop.stop()
        unc_us = client.clock_sync.uncertainty_ns / 1e3
        acked_frames, missing = _check_every_frame_once(client, sent)
        events = client.drain_link_events()
    finally:
        client.close()
        dev.stop()
    assert _kinds(events) == [K.CONNECT, K.TIMEOUT, K.CONNECT, K.REBOOT, K.CONNECT]
    rising = [t for t, level in dev.edges() if level == 1]
    # every edge on the wire is a pulse logged as ACKed; the reset may cut one that was ACKed but not yet emitted
    assert len(acked_frames) - 5 <= len(rising) <= len(acked_frames)
    # and none started later than its deadline (the edge log is host monotonic time, exactly)
    writes_us = sorted(t // 1000 for t, st in sent.values() if st is S.SENT)
    base = writes_us[0]
    for edge32 in rising:  # the device clock is CLOCK_MONOTONIC µs, 32 bits: unwrap near the run
        edge = base + ((edge32 - base + (1 << 31)) % (1 << 32)) - (1 << 31)
        wrote = max(w for w in writes_us if w <= edge + 1)
        assert edge - wrote <= 4000 + 2 * unc_us + 200, (edge - wrote, unc_us)
    assert {p.status for p in missing} <= {S.LINK_TIMEOUT, S.NO_ACK, S.LATE, S.REBOOTED}


def test_pings_come_faster_until_the_clock_rate_is_fitted():
    from firmware_bridge.clocksync import PingSample
    from firmware_bridge.portwriter import RATE_FIT_PING_INTERVAL_NS
    sync = ClockSync()
    writer = PortWriter(_Wire(), SimpleNamespace(now_ns=lambda: 0), sync, PulseLedger(), LinkCounters(), 10**9,
                        max_pulse_delay_us=4000)
    assert writer._ping_interval_ns() == RATE_FIT_PING_INTERVAL_NS
    for k in range(16):  # 0.3 s apart, equally quick: the fit takes the first 8, 2.1 s apart
        h0 = 10**12 + k * 300_000_000
        sync.add(PingSample(h0, h0 // 1000 + 50, h0 // 1000 + 50, h0 + 100_000))
    assert sync.rate_fitted and writer._ping_interval_ns() == 10**9
