"""Steady-state allocation check of the loop (tracemalloc), on fakes and on the real parts."""

import gc
import tracemalloc

from controller.clock import FakeClock
from helpers.loop import make_rig


def _growth_bytes(loop, clock, warm_slots=300, measured_slots=1200, windows=3):
    """Net traced-memory growth over the last of ``windows`` windows of ``measured_slots`` slots.

    The first windows absorb one-off warm-up (caches and free lists of numpy,
    onnxruntime, moderngl); a per-frame allocation that is kept would grow
    every window by ``measured_slots`` times its size.
    """
    if loop.run_ is None:
        loop.submit("start", {"seed": 1})
        loop.apply_commands()
    run = loop.run_
    for _ in range(warm_slots):
        loop.step()
    gc.collect()
    gc.disable()
    growth = []
    try:
        tracemalloc.start()
        for _ in range(windows):
            before = tracemalloc.get_traced_memory()[0]
            for _ in range(measured_slots):
                loop.step()
            growth.append(tracemalloc.get_traced_memory()[0] - before)
        tracemalloc.stop()
    finally:
        gc.enable()
    return growth[-1], run


def test_loop_slot_allocates_nothing_in_steady_state():
    loop, runs, target, device, clock = make_rig(clock=FakeClock())
    growth, run = _growth_bytes(loop, clock, windows=1)
    assert run.k == 1500
    # 1200 frames: any per-frame leak of even one small object (>= 16 B) would exceed this
    assert growth < 4096, growth


def test_loop_with_drops_and_interpolation_allocates_nothing():
    # 60 Hz model on a 120 Hz display interpolates every other slot; a stall causes drops
    loop, runs, target, device, clock = make_rig({"model": {"fps": 60.0}}, clock=FakeClock())
    loop.submit("start", {"seed": 1})
    loop.apply_commands()
    run = loop.run_
    run.stall_at, run.stall_ns = 100, 50_000_000  # warm-up: the drop path runs once
    for _ in range(300):
        loop.step()
    run.stall_at = 900  # measured window: 5 more drops (50 ms = 6 T; slot +6 is on time)
    growth, run = _growth_bytes(loop, clock, warm_slots=0, windows=1)
    assert run.dropped == 10
    assert growth < 4096, growth


def test_loop_on_the_real_model_and_headless_target_allocates_nothing(rig_bundle):
    """RuntimeModel (ONNX, with prepare-ahead) + HeadlessTarget (EGL): no growth over 600 slots."""
    from controller.render.headless import HeadlessTarget
    from controller.render.scene import RenderSettings
    from controller.runtime_model import RuntimeModel
    from conftest import require_egl
    require_egl()
    clock = FakeClock()
    loop, runs, _, device, clock = make_rig(model=RuntimeModel.load(rig_bundle), clock=clock)
    target = HeadlessTarget((64, 48), RenderSettings(samples=0), clock=clock)
    loop.target = target
    try:
        growth, run = _growth_bytes(loop, clock, warm_slots=200, measured_slots=200, windows=3)
    finally:
        target.close()
    assert run.k == 800 and device.count == 800
    assert growth < 1024, growth  # a 16-byte per-frame leak would show as 3.2 kB
