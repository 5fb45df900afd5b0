"""The device's HEARTBEAT count of edges settles pulses whose every report was lost (PulseLedger.count_edges)."""

from __future__ import annotations

from firmware_bridge import messages as m
from firmware_bridge.host import SyncClient
from firmware_bridge.linkevents import LinkEventKind
from firmware_bridge.pulses import COUNT_MARGIN_US, NO_ACK_KEPT, MissingPulse, PulseLedger, PulseStatus
from firmware_bridge.simdevice import SimDevice, SimDeviceParams
from firmware_bridge.transports.sim import SimTransport

from helpers.bridge import LENIENT, run_frames, wait_for

PERIOD_NS, PERIOD_US = 8_333_333, 8_333
BASE = 1000  # the device's count at the first HEARTBEAT (edges of an earlier session)


def _ledger_after(acked: list[bool]) -> PulseLedger:
    """A ledger whose first HEARTBEAT (count BASE) found nothing in doubt, then frames 0.. with these ACKs."""
    led = PulseLedger(capacity=64)
    led.new_connection()
    assert led.count_edges(BASE, 5_000, 10**9) is None  # learns the offset
    for i, ok in enumerate(acked):
        led.complete(led.publish(i, i, 10**9 + i * PERIOD_NS, 20_000 + i * PERIOD_US), True)
    for i, ok in enumerate(acked):
        if ok:
            led.on_ack(i)  # the open ones before it become NO_ACK
    return led


def _hb_after(n_frames: int) -> tuple[int, int]:
    """(device us, host ns) of a HEARTBEAT well after the deadlines of ``n_frames`` frames."""
    return 20_000 + n_frames * PERIOD_US + 10_000, 10**9 + n_frames * PERIOD_NS + 20_000_000


def _later(led: PulseLedger) -> list[MissingPulse]:
    return list(led.missing)


def test_a_count_that_says_every_unreported_pulse_fired_makes_them_fired():
    led = _ledger_after([True] * 6 + [False, False] + [True, True])
    t_us, rx_ns = _hb_after(10)
    said = led.count_edges(BASE + 10, t_us, rx_ns)
    assert said is not None and said.settled and (said.first_frame_id, said.last_frame_id) == (6, 7)
    assert (said.frames, said.fired) == (2, 2) and "all fired" in said.describe()
    assert _later(led)[-2:] == [MissingPulse(6, PulseStatus.FIRED), MissingPulse(7, PulseStatus.FIRED)]
    assert led.counts[PulseStatus.NO_ACK] == 0 and led.counts[PulseStatus.FIRED] == 2 and led.revised == 2
    assert led.count_edges(BASE + 10, t_us + 100_000, rx_ns + 10**8) is None  # nothing left to settle


def test_a_count_that_says_none_fired_makes_them_no_edge():
    led = _ledger_after([True] * 6 + [False, False] + [True, True])
    said = led.count_edges(BASE + 8, *_hb_after(10))
    assert said.settled and said.fired == 0 and "none fired" in said.describe()
    assert led.counts[PulseStatus.NO_EDGE] == 2 and led.counts[PulseStatus.NO_ACK] == 0


def test_some_fired_is_counted_once_and_the_next_loss_is_exact_again():
    led = _ledger_after([True] * 6 + [False, False, False] + [True])
    t_us, rx_ns = _hb_after(10)
    said = led.count_edges(BASE + 7 + 2, t_us, rx_ns)  # 7 ACKed, 2 of the 3 unreported fired
    assert not said.settled and (said.frames, said.fired) == (3, 2) and "2 fired, which is unknown" in said.describe()
    assert led.edges_unattributed == 2 and led.counts[PulseStatus.NO_ACK] == 3  # which ones is not known
    for i in (10, 11, 12):
        led.complete(led.publish(i, i, 10**9 + i * PERIOD_NS, 20_000 + i * PERIOD_US), True)
    led.on_ack(10)
    led.on_ack(12)  # 11 NO_ACK
    said = led.count_edges(BASE + 9 + 2 + 1, *_hb_after(13))  # ... and 11 fired
    assert said.settled and (said.first_frame_id, said.fired) == (11, 1)
    assert _later(led)[-1] == MissingPulse(11, PulseStatus.FIRED) and led.edges_unattributed == 2


def test_a_pulse_still_open_at_the_heartbeat_keeps_an_unclear_count_in_doubt():
    led = _ledger_after([True] * 6 + [False, False] + [True] + [False])  # 9: open, no report yet
    t_us, rx_ns = _hb_after(10)
    assert led.count_edges(BASE + 7 + 1, t_us, rx_ns) is None  # 1 lost: of 6, 7 or the open 9?
    assert led.counts[PulseStatus.NO_ACK] == 2
    said = led.count_edges(BASE + 7 + 3, t_us, rx_ns)  # 3 lost: 6, 7 and 9 all fired
    assert said.settled and said.fired == 2
    led.on_ack(9)  # its report came after all: counted once
    assert led.count_edges(BASE + 10, t_us + 100_000, rx_ns + 10**8) is None and led.count_mismatches == 0


def test_a_pulse_whose_deadline_is_not_before_the_heartbeat_is_in_doubt():
    led = _ledger_after([True] * 6 + [False, False] + [True])
    t_us = 20_000 + 7 * PERIOD_US + COUNT_MARGIN_US // 2  # 7's deadline is within the margin before it
    rx_ns = 10**9 + 10 * PERIOD_NS
    said = led.count_edges(BASE + 7 + 2, t_us, rx_ns)  # 2 lost: 6 is due, 7 in doubt, both fired
    assert said.settled and (said.first_frame_id, said.last_frame_id, said.fired) == (6, 6, 1)
    said = led.count_edges(BASE + 9, t_us + 100_000, rx_ns + 10**8)  # later: 7 is due, and it fired
    assert said.settled and (said.first_frame_id, said.fired) == (7, 1)


def test_the_offset_waits_for_a_heartbeat_with_nothing_in_doubt():
    led = PulseLedger(capacity=16)
    led.new_connection()
    led.complete(led.publish(0, 0, 100, 50_000), True)  # open, written before the HEARTBEAT arrived
    assert led.count_edges(BASE, 10_000, 200) is None
    led.sweep(10**10, 10**9)  # NO_ACK; its deadline is after the HEARTBEAT's time: still in doubt
    assert led.count_edges(BASE, 40_000, 10**10) is None
    led.on_ack(0)  # no: the ACK of a resolved pulse is unexpected; 0 stays NO_ACK
    assert led.count_edges(BASE + 1, 60_000, 10**10) is None  # now due, but no offset was ever learnt
    assert led.counts[PulseStatus.NO_ACK] == 1


def test_a_count_the_ledger_cannot_explain_relearns_the_offset():
    led = _ledger_after([True] * 6 + [False, False] + [True, True])
    t_us, rx_ns = _hb_after(10)
    assert led.count_edges(BASE + 5, t_us, rx_ns) is None  # fewer edges than ACKed: another boot
    assert led.count_mismatches == 1 and led.counts[PulseStatus.NO_ACK] == 2  # the kept ones are let go
    assert led.count_edges(BASE + 50, t_us, rx_ns) is None  # the new offset (nothing in doubt)
    led.complete(led.publish(10, 10, rx_ns, t_us + 5_000), True)
    led.complete(led.publish(11, 11, rx_ns + PERIOD_NS, t_us + 5_000 + PERIOD_US), True)
    led.on_ack(11)
    said = led.count_edges(BASE + 52, t_us + 100_000, rx_ns + 10**8)
    assert said.settled and (said.first_frame_id, said.fired) == (10, 1)


def test_a_new_connection_forgets_the_last_ones_pulses_and_the_count_wraps():
    led = _ledger_after([True] * 6 + [False, False] + [True, True])
    led.new_connection()
    assert led.count_edges(0xFFFF_FFF0, *_hb_after(10)) is None  # learns afresh; 6 and 7 are not its
    for i in (10, 11, 12):
        led.complete(led.publish(i, i, 10**9 + i * PERIOD_NS, 20_000 + i * PERIOD_US), True)
    led.on_ack(12)
    said = led.count_edges((0xFFFF_FFF0 + 3) & 0xFFFF_FFFF, *_hb_after(13))
    assert said.settled and (said.first_frame_id, said.last_frame_id, said.fired) == (10, 11, 2)
    assert led.counts[PulseStatus.NO_ACK] == 2  # the last connection's are left as they were


def test_more_unreported_pulses_than_kept_give_up_the_offset():
    led = PulseLedger(capacity=1024)
    led.new_connection()
    led.count_edges(0, 1_000, 1)
    n = NO_ACK_KEPT + 1
    for i in range(n + 1):
        led.complete(led.publish(i, i % 256, 10 + i, 2_000), True)
    led.on_ack(n)
    assert led.count_edges(n + 1, 100_000, 10**9) is None  # the offset went with the overflow
    assert led.counts[PulseStatus.NO_ACK] == n


class AckLosingDevice(SimDevice):
    """The simulated device, but the ACK_MASKs of frames in :attr:`lose` never reach the host."""

    lose: range = range(0)

    def _send(self, message: m.Message, host_ns: int) -> None:
        if isinstance(message, m.AckMask) and message.frame_id in self.lose:
            self._seq = (self._seq + 1) & 0xFF  # sent, and destroyed on the cable
            return
        super()._send(message, host_ns)


class AckLosingTransport(SimTransport):
    """``sim://`` whose device's ACK_MASKs for the frames in ``lose`` are destroyed on the way."""

    def __init__(self, lose: range):
        super().__init__("sim://")
        self.device = AckLosingDevice(SimDeviceParams(), self._clock.now_ns())
        self.device.lose = lose


def test_pulses_whose_reports_a_long_burst_destroyed_are_settled_by_the_heartbeat_count():
    """40 frames without a report: the next ACK_MASK settles 32, the HEARTBEAT count the other 8."""
    tr = AckLosingTransport(range(20, 60))
    client = SyncClient(tr, ack_timeout_ms=200, **LENIENT).open()
    try:
        assert wait_for(lambda: client.counters()["heartbeats"] >= 2)  # one with nothing in doubt: the offset
        run_frames(client, 80, period_s=0.003)
        driven = {p.frame_id for p in tr.device.pin_log if p.frame_id >= 0}
        on_wire: dict[int, PulseStatus] = {}

        def settled() -> bool:
            on_wire.update({a.frame_id: PulseStatus.ACKED for a in client.drain_acks()})
            on_wire.update({p.frame_id: p.status for p in client.drain_missing()})
            return set(driven) <= {f for f, s in on_wire.items() if s in (PulseStatus.ACKED, PulseStatus.FIRED)}
        assert wait_for(settled, timeout_s=15.0), {f: s.name for f, s in on_wire.items() if f not in range(28, 80)}
        events = [e for e in client.drain_link_events() if e.kind is LinkEventKind.EDGE_COUNT]
        c = client.counters()
    finally:
        client.close()
    assert len(driven) == 80 and set(range(20, 28)) <= {f for f, s in on_wire.items() if s is PulseStatus.FIRED}
    assert events and events[0].first_frame_id == 20 and "all fired" in events[0].detail
    assert c["edges_unattributed"] == 0 and c["edge_count_mismatches"] == 0 and c["missing_no_ack"] == 0
