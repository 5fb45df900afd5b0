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


def _simulate(client, clock, first: int, frames: int) -> int:
    """Run ``frames`` frames from frame id ``first``; return how many were SENT."""
    sent = 0
    for k in range(first, first + frames):
        clock.advance(PERIOD_NS)
        client.on_present(k % 2 == 0, clock.now_ns())
        sent += client.send_pulse(k) is PulseStatus.SENT
        if k % 12 == 11:
            _settle(client)
        if k % 120 == 119:  # once a simulated second: what the log writer takes
            client.drain_acks(), client.drain_photodiode(), client.drain_missing(), client.drain_events()
            client.counters()
    return sent


def test_traced_memory_is_flat_over_simulated_minutes():
    clock = FakeClock(start_ns=time.monotonic_ns())
    tr = SimTransport("sim://?display_latency_us=9000&rx_queue_frames=64", clock=clock)  # no link latency
    client = SyncClient(tr, clock=clock, ping_interval_s=0.25, **LENIENT).open()  # fake time runs ahead of PONG reads
    tracemalloc.start()
    try:
        # 20 s: every bounded ring (pin log 8.5 s, 64-sample clock-sync window at 4 PINGs/s) has
        # turned over once under tracing, so replacing an old entry no longer counts as growth
        warm = 20 * 120
        assert _simulate(client, clock, 0, warm) == warm
        gc.collect()
        base = tracemalloc.get_traced_memory()[0]
        measured = 90 * 120  # 90 more simulated seconds
        assert _simulate(client, clock, warm, measured) == measured
        gc.collect()
        growth = tracemalloc.get_traced_memory()[0] - base
        tracemalloc.stop()
        c = client.counters()
    finally:
        tracemalloc.stop()
        client.close()
    assert c["acked"] == warm + measured and c["photodiode_events"] >= warm + measured - 2  # 9 ms display latency
    assert c["heartbeats"] >= 109 and c["pongs"] >= 2 * 109  # minutes of device time did pass
    assert len(tr.device.pin_log) == tr.device.pin_log.maxlen
    # 10,800 frames: a leak of one 16-byte object per frame would be 173 kB (measured: ~6 kB)
    assert growth < 64 * 1024, growth
