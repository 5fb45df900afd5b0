"""Steady-state allocation check of the loop (tracemalloc), on fakes and on the real parts."""

import gc
import tracemalloc

from controller.clock import FakeClock
from test_loop_helpers import make_rig


def _growth_bytes(loop, clock, warm_slots=300, measured_slots=1200):
    """Net traced-memory growth over ``measured_slots`` slots after ``warm_slots`` warm-up."""
    loop.submit("start", {"seed": 1})
    loop._apply_commands()
    run = loop.run_
    for _ in range(warm_slots):
        loop._run_slot(run)
    gc.collect()
    gc.disable()
    try:
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(measured_slots):
            loop._run_slot(run)
        after = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
    finally:
        gc.enable()
    return after - before, run


def test_loop_slot_allocates_nothing_in_steady_state():
    loop, runs, target, device, clock = make_rig(clock=FakeClock())
    growth, run = _growth_bytes(loop, clock)
    assert run.k == 1500
    # 1200 frames: any per-frame leak of even one small object (>= 16 B) would exceed this
    assert growth < 4096, growth


def test_loop_with_drops_and_interpolation_allocates_nothing():
    # 60 Hz model on a 120 Hz display interpolates every other slot; a stall causes drops
    loop, runs, target, device, clock = make_rig({"model": {"fps": 60.0}}, clock=FakeClock())
    loop.submit("start", {"seed": 1})
    loop._apply_commands()
    run = loop.run_
    run.stall_at, run.stall_ns = 100, 50_000_000  # warm-up: the drop path runs once
    for _ in range(300):
        loop._run_slot(run)
    run.stall_at = 900  # measured window: 5 more drops (50 ms = 6 T; slot +6 is on time)
    growth, run = _growth_bytes(loop, clock, warm_slots=0)
    assert run.dropped == 10
    assert growth < 4096, growth
