"""The pulse outcome codes and the ledger of written pulses (firmware_bridge.pulses)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.pulses import IMMEDIATE, LATER, MissingPulse, PulseLedger, PulseStatus


def test_status_codes_fit_a_uint8_column_and_have_log_names():
    assert all(0 <= s <= 255 for s in PulseStatus) and PulseStatus.NONE == 0
    assert PulseStatus.SENT in IMMEDIATE and PulseStatus.BUSY in LATER and PulseStatus.NO_ACK not in IMMEDIATE
    assert MissingPulse(3, PulseStatus.NO_ACK).reason == "no_ack"
    assert {s.name.lower() for s in PulseStatus} >= {"sent", "no_device", "disconnected", "would_block", "busy"}


def _publish(ledger, frame_id, seq, t_ns, ok=True):
    ledger.complete(ledger.publish(frame_id, seq, t_ns), ok)


@settings(deadline=None)
@given(st.lists(st.sampled_from(["ack", "silent", "failed"]), min_size=1, max_size=80))
def test_every_written_pulse_is_resolved_exactly_once(fates):
    """ACKs arrive in order for some pulses; the others become missing; failed writes are never resolved."""
    led = PulseLedger(capacity=128)
    for i, fate in enumerate(fates):
        _publish(led, i, i % 256, t_ns=i, ok=fate != "failed")
    for i, fate in enumerate(fates):
        if fate == "ack":
            assert led.on_ack(i) == i
    led.sweep(now_ns=10**9, timeout_ns=1000)
    missing = [p.frame_id for p in led.missing]
    assert missing == [i for i, f in enumerate(fates) if f == "silent"]  # in order, once each
    assert led.acked == fates.count("ack") and led.in_flight() == 0
    assert led.on_ack(0) == -1 and led.unexpected_acks == 1


def test_busy_then_ack_then_link_loss():
    led = PulseLedger()
    for seq, fid in enumerate((10, 11, 12, 13)):
        _publish(led, fid, seq, 0)
    assert led.on_refused(1, PulseStatus.BUSY)
    assert led.on_ack(12) == 12  # 10 had no ACK before 12's: missing
    assert led.resolve_all(PulseStatus.DISCONNECTED) == 1
    assert list(led.missing) == [(11, PulseStatus.BUSY), (10, PulseStatus.NO_ACK), (13, PulseStatus.DISCONNECTED)]
    assert [led.counts[s] for s in (PulseStatus.BUSY, PulseStatus.NO_ACK, PulseStatus.DISCONNECTED)] == [1, 1, 1]


def test_an_ack_for_a_pulse_still_being_written_matches_it():
    """The slot is published before the bytes go out, so a fast ACK is never 'unexpected'."""
    led = PulseLedger()
    slot = led.publish(7, 0, 0)
    assert led.on_ack(7) == 7  # the reader saw the ACK before the writer called complete()
    led.complete(slot, True)
    led.sweep(10**12, 1)
    assert led.acked == 1 and not led.missing


def test_ack_carries_the_low_32_bits_of_the_frame_id():
    led = PulseLedger()
    _publish(led, 2**32 + 5, 0, 0)
    assert led.on_ack(5) == 2**32 + 5


def test_the_ring_is_bounded_and_reports_full():
    led = PulseLedger(capacity=4, missing_max=2)
    for i in range(4):
        _publish(led, i, i, 0)
    assert led.full()
    led.sweep(10, 5)  # all four time out; the missing deque keeps the last 2 and counts the rest
    assert not led.full() and led.counts[PulseStatus.NO_ACK] == 4
    assert [p.frame_id for p in led.missing] == [2, 3] and led.missing_overflow == 2
    _publish(led, 9, 9, 20)
    assert led.on_ack(9) == 9  # slots are reused after the wrap
