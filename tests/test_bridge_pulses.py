"""The pulse outcome codes and the ledger of written pulses (firmware_bridge.pulses)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge import messages as m
from firmware_bridge.pulses import IMMEDIATE, LATER, ON_THE_WIRE, MissingPulse, PulseLedger, PulseStatus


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


def test_an_ack_mask_settles_the_lost_acks_before_it():
    """Frames 10-15 written; 15's ACK_MASK says 14, 12, 11 fired and 13 did not; 10 is beyond its bits."""
    led = PulseLedger()
    for seq, fid in enumerate((10, 11, 12, 13, 14, 15)):
        _publish(led, fid, seq, 0)
    pos = led.match_ack(15)
    timed = led.settle_before(pos, 15, fired_before=0b1101, bits=4)
    assert led.frame_at(timed) == 14  # the lowest set bit: the mask's prev_t_us is its edge, left to ACK
    led.resolve_ack(timed)
    led.resolve_ack(pos)
    assert sorted(led.missing) == [(10, PulseStatus.NO_ACK), (11, PulseStatus.FIRED), (12, PulseStatus.FIRED),
                                   (13, PulseStatus.NO_EDGE)]
    assert led.acked == 2 and led.in_flight() == 0
    assert ON_THE_WIRE == {PulseStatus.ACKED, PulseStatus.FIRED} and ON_THE_WIRE <= LATER


def test_an_ack_mask_with_no_bit_set_says_no_earlier_pulse_fired():
    led = PulseLedger()
    for seq, fid in enumerate((1, 2, 3)):
        _publish(led, fid, seq, 0)
    pos = led.match_ack(3)
    assert led.settle_before(pos, 3, fired_before=0) == -1
    led.resolve_ack(pos)
    assert list(led.missing) == [(1, PulseStatus.NO_EDGE), (2, PulseStatus.NO_EDGE)]


@settings(deadline=None)
@given(st.lists(st.integers(1, 40), min_size=1, max_size=60), st.integers(0, 2**32 - 1))
def test_fired_mask_bits_name_exactly_the_fired_frames_among_the_32_before(steps, start):
    """Fire frames with random gaps (ids wrap at 2^32): each mask's bit i is 'frame f-1-i fired'."""
    frame, fired, prev, mask = start, [], -1, 0
    for step in steps:
        frame = (frame + step) & 0xFFFFFFFF
        mask = m.fired_mask_after(prev, mask, frame)
        want = sum(1 << i for i in range(m.ACK_MASK_BITS) if (frame - 1 - i) & 0xFFFFFFFF in fired[-32:])
        assert mask == want
        fired.append(frame)
        prev = frame


def test_fired_mask_restarts_when_frame_ids_go_back_or_repeat():
    assert m.fired_mask_after(-1, 0, 5) == 0
    assert m.fired_mask_after(5, 0, 6) == 1 and m.fired_mask_after(6, 1, 7) == 3
    assert m.fired_mask_after(7, 3, 7) == 0 and m.fired_mask_after(7, 3, 2) == 0
    assert m.fired_mask_after(7, 3, 7 + 32) == 1 << 31 and m.fired_mask_after(7, 3, 7 + 33) == 0


def test_pulses_left_by_a_link_loss_can_be_revised_once():
    led = PulseLedger()
    for seq, fid in enumerate((20, 21, 22, 23)):
        _publish(led, fid, seq, 0)
    assert led.resolve_all(PulseStatus.LINK_TIMEOUT) == 4
    assert led.revise(21, PulseStatus.ACKED) == 21 and led.revise(21, PulseStatus.ACKED) == -1  # once
    led.revise_fired(24, fired_before=0b101, bits=32)  # bit 0: frame 23, bit 2: frame 21 (done already)
    assert led.counts[PulseStatus.LINK_TIMEOUT] == 2 and led.acked == 1 and led.counts[PulseStatus.FIRED] == 1
    assert list(led.missing)[-1] == (23, PulseStatus.FIRED) and led.revised == 2
    led2 = PulseLedger()
    _publish(led2, 30, 0, 0)
    led2.resolve_all(PulseStatus.CLOSED)  # closed by us: not a link loss, nothing to revise
    assert led2.revise(30, PulseStatus.ACKED) == -1
