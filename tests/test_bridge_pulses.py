"""The loop->writer pulse ring, the doorbell, and ACK gap accounting (firmware_bridge.pulses)."""

from __future__ import annotations

import threading
from collections import deque

from hypothesis import given
from hypothesis import strategies as st

from firmware_bridge.pulses import AckTracker, Doorbell, PulseRing


@given(st.integers(1, 8), st.lists(st.one_of(st.integers(0, 10**6), st.none()), max_size=200))
def test_ring_matches_a_drop_oldest_fifo(capacity, ops):
    """push = int, pop = None; the ring behaves as deque(maxlen) and reports each dropped id."""
    ring, model, t = PulseRing(capacity), deque(), 0
    for op in ops:
        t += 1
        if op is None:
            expect = model.popleft() if model else None
            got = ring.pop()
            assert (got[0] if got else None) == (expect[0] if expect else None)
        else:
            dropped = model.popleft()[0] if len(model) == capacity else -1
            model.append((op, t))
            assert ring.push(op, t) == dropped
        assert len(ring) == len(model)


def test_drop_older_than_keeps_the_fresh_ones_in_order():
    ring = PulseRing(8)
    for i in range(6):
        ring.push(100 + i, i * 10)
    assert ring.drop_older_than(25) == [100, 101, 102]
    assert ring.pop_all() == [103, 104, 105]


def test_doorbell_wakes_a_waiter_and_merges_rings():
    bell = Doorbell()
    assert bell.wait(0.0) is False
    bell.ring()
    bell.ring()
    assert bell.wait(0.0) is True and bell.wait(0.0) is False
    woke = []
    t = threading.Thread(target=lambda: woke.append(bell.wait(5.0)))
    t.start()
    bell.ring()
    t.join(5)
    assert woke == [True]


@given(st.lists(st.booleans(), min_size=1, max_size=60))
def test_ack_tracker_accounts_every_frame_exactly_once(acked_mask):
    """ACKs arrive in order for a subset of frames; the rest become missing, with no double counting."""
    tr = AckTracker(ack_timeout_ns=1000)
    for i in range(len(acked_mask)):
        tr.sent(i % 256, i, sent_ns=i)
    for i, ok in enumerate(acked_mask):
        if ok:
            assert tr.on_ack(i)
    tr.sweep(now_ns=10**9)
    missing = {p.frame_id for p in tr.missing}
    acked = {i for i, ok in enumerate(acked_mask) if ok}
    assert missing == set(range(len(acked_mask))) - acked and tr.acked == len(acked)
    assert len(tr) == 0 and not tr.on_ack(0) and tr.unexpected_acks == 1


def test_ack_tracker_busy_and_disconnect_reasons():
    tr = AckTracker()
    for seq, fid in enumerate((10, 11, 12, 13)):
        tr.sent(seq, fid, 0)
    assert tr.on_refused(1, "busy")
    assert tr.on_ack(12)  # 10 had no ACK before 12: missing
    tr.disconnect()
    assert list(tr.missing) == [(11, "busy"), (10, "no_ack"), (13, "disconnected")]
    assert tr.counts["busy"] == tr.counts["no_ack"] == tr.counts["disconnected"] == 1
