"""Memory stays flat: minutes of simulated 120 Hz pulsing through SyncClient and sim:// (fake clock).

The test thread plays the rig: it advances a fake clock by one frame period,
presents (``on_present``) and pulses; every 12 frames it waits (in real time)
until the reader thread has taken up the ACKs, and every simulated second it
drains everything like the session log writer does. Every bounded structure
(ring, queues, the device's pin log, clock-sync window) is full after the
warm-up, so whatever the traced memory still gains per frame is a leak.
"""

from __future__ import annotations

import gc
import time
from collections import Counter
import tracemalloc

from controller.clock import FakeClock
from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus
from firmware_bridge.transports.sim import SimTransport

from helpers.bridge import LENIENT

PERIOD_NS = 1_000_000_000 // 120


def _settle(client, timeout_s: float = 10.0) -> None:
    """Wait (real time, fine-grained) until the reader thread has resolved every pulse written."""
    ledger, deadline = client.link.ledger, time.monotonic() + timeout_s
    while ledger.in_flight() and time.monotonic() < deadline:
        time.sleep(0.0002)
    assert not ledger.in_flight(), client.counters()


def _catch_up(client, presented: int, timeout_s: float = 10.0) -> None:
    """Wait (real time) until the reader has taken up the photodiode edges of the first
    ``presented`` frames, so the fake clock never runs ahead of a reader that a loaded machine
    preempts (the simulated photodiode misses a present it is handed after the fact)."""
    deadline = time.monotonic() + timeout_s
    while client.counters()["photodiode_events"] < presented and time.monotonic() < deadline:
        time.sleep(0.0002)


def _simulate(client, clock, first: int, frames: int) -> Counter:
    """Run ``frames`` frames from frame id ``first``; return the count of each send status.

    A pulse is CONTENDED (not sent) when the reader thread holds the write lock for a clock-sync
    PING longer than the pulse path waits; on a loaded machine a reader preempted in its write makes
    a run of them. Every other status would be a fault here.
    """
    statuses = Counter()
    for k in range(first, first + frames):
        clock.advance(PERIOD_NS)
        client.on_present(k % 2 == 0, clock.now_ns())
        statuses[client.send_pulse(k)] += 1
        if k % 12 == 11:
            _settle(client)
            _catch_up(client, k - 2)
        if k % 120 == 119:  # once a simulated second: what the log writer takes
            client.drain_acks(), client.drain_photodiode(), client.drain_missing(), client.drain_events()
            client.counters()
    assert set(statuses) <= {PulseStatus.SENT, PulseStatus.CONTENDED}, statuses
    return statuses


def test_traced_memory_is_flat_over_simulated_minutes():
    clock = FakeClock(start_ns=time.monotonic_ns())
    tr = SimTransport("sim://?display_latency_us=9000&rx_queue_frames=64", clock=clock)  # no link latency
    client = SyncClient(tr, clock=clock, ping_interval_s=0.25, **LENIENT).open()  # fake time runs ahead of PONG reads
    tracemalloc.start()
    try:
        # 20 s: every bounded ring (pin log 8.5 s, 64-sample clock-sync window at 4 PINGs/s) has
        # turned over once under tracing, so replacing an old entry no longer counts as growth
        warm = 20 * 120
        sent = _simulate(client, clock, 0, warm)[PulseStatus.SENT]
        gc.collect()
        base = tracemalloc.get_traced_memory()[0]
        measured = 90 * 120  # 90 more simulated seconds
        sent += _simulate(client, clock, warm, measured)[PulseStatus.SENT]
        gc.collect()
        growth = tracemalloc.get_traced_memory()[0] - base
        tracemalloc.stop()
        c = client.counters()
    finally:
        tracemalloc.stop()
        client.close()
    assert c["acked"] == sent == c["pulses_sent"] and sent + c["pulses_contended"] == warm + measured
    assert c["photodiode_events"] >= warm + measured - 2, str(c)  # 9 ms display latency
    assert c["heartbeats"] >= 109 and c["pongs"] >= 2 * 109, str(c)  # minutes of device time did pass
    assert len(tr.device.pin_log) == tr.device.pin_log.maxlen
    # 10,800 frames: a leak of one 16-byte object per frame would be 173 kB (measured: ~6 kB)
    assert growth < 64 * 1024, growth
