"""The soak's accounting (benchmarks.soak_report.account) on hand-made frames and edges."""

from __future__ import annotations

import numpy as np

from benchmarks.soak_report import account
from firmware_bridge.pulses import PulseStatus

MS = 1_000_000


def _frames(rows: list[tuple[int, int, int, PulseStatus]]) -> dict:
    """Frame rows ``(frame_id, presented_ns, pulse_ns, status)`` as the columns ``read_frames`` gives."""
    n = len(rows)
    return {"frame_id": np.array([r[0] for r in rows]), "presented_ns": np.array([r[1] for r in rows]),
            "pulse_ns": np.array([r[2] for r in rows]), "pulse_status": np.array([int(r[3]) for r in rows]),
            "dropped": np.zeros(n, dtype=np.int64), "device_pulse_us": np.full(n, -1),
            "device_pulse_host_ns": np.full(n, -1)}


def test_an_edge_belongs_to_the_latest_present_before_it_even_when_send_pulse_returned_after_it():
    """Frame 2's pulse went out right after its present; its loop thread was preempted before it logged
    ``pulse_ns``, 5 µs after the edge. The edge is frame 2's (0.3 ms after present), not frame 1's (8.6 ms)."""
    t1, t2 = 10_000 * MS, 10_000 * MS + 8_333_333
    frames = _frames([(1, t1, t1 + 100_000, PulseStatus.FIRED), (2, t2, t2 + 305_000, PulseStatus.FIRED),
                      (3, t2 + 8_333_333, t2 + 8_433_333, PulseStatus.NO_EDGE)] +
                     [(4 + i, t2 + (2 + i) * 8_333_333, t2 + (2 + i) * 8_333_333 + 1, PulseStatus.NO_EDGE)
                      for i in range(200)])  # the tail: the kill -9 window is after the edges
    edges = [((t1 + 2 * MS) // 1000, t1 + 2 * MS, 0), ((t2 + 300_000) // 1000, t2 + 300_000, 0)]
    acc = account(frames, edges, faults=[], max_pulse_delay_ms=4.0)
    assert acc["fired_with_edge"] == 2 and acc["fired_without_edge_count"] == 0
    assert acc["late_vs_present"] == 0 and acc["edge_minus_present"]["max_ms"] < 2.1
