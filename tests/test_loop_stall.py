"""The loop on a fake clock: exact drops for an injected stall, content independent of timing."""

import numpy as np

from controller.records import COL_DROPPED, COL_FRAME, COL_PRESENTED, COL_SCHEDULED, COL_STARTED
from helpers.loop import make_rig, ring_rows

PERIOD_NS = 8_333_333  # 1/120 s, floor


def _run(seconds=0.5, stall=None, **kw):
    loop, runs, target, device, clock = make_rig(**kw)
    loop.submit("start", {"seconds": seconds, "seed": 3})
    if stall is not None:
        loop.submit("stall", stall)
    loop.run()
    return runs[0], device, loop


def test_no_stall_no_drops_and_one_pulse_per_frame():
    run, device, loop = _run()
    times, flags, _, _ = ring_rows(run)
    assert len(times) == 60 and run.dropped == 0 and loop.state == "shutdown"
    assert np.array_equal(device.pulses[:device.count], np.arange(60))
    # on a fake clock every frame starts exactly on its deadline
    assert np.array_equal(times[:, COL_STARTED], times[:, COL_SCHEDULED])
    assert np.all(np.diff(times[:, COL_SCHEDULED]) // 10 == PERIOD_NS // 10)


def test_stall_drops_exactly_the_slots_it_covers():
    # a stall of 5.3 periods in frame 10: slots 11..14 start > T/2 late -> dropped; 15 is 0.3 T late -> shown
    stall_ms = 5.3 * 1000 / 120
    run, device, _ = _run(stall={"frame": 10, "ms": stall_ms})
    times, flags, _, _ = ring_rows(run)
    dropped = times[flags[:, COL_DROPPED] == 1, COL_FRAME]
    assert dropped.tolist() == [11, 12, 13, 14]
    assert run.dropped == 4
    assert 11 not in device.pulses[:device.count] and 15 in device.pulses[:device.count]
    assert np.all(times[flags[:, COL_DROPPED] == 1, COL_PRESENTED] == -1)
    # the schedule did not slip: frame 15 is still due at t0 + 15 T
    assert times[15, COL_SCHEDULED] - times[0, COL_SCHEDULED] == 15 * 1_000_000_000 // 120


def test_stall_over_threshold_boundary():
    # 1.6 periods: slot 11 starts 0.6 T late -> dropped; slot 12 is on time (stall ended before it)
    run, _, _ = _run(stall={"frame": 10, "ms": 1.6 * 1000 / 120})
    times, flags, _, _ = ring_rows(run)
    assert times[flags[:, COL_DROPPED] == 1, COL_FRAME].tolist() == [11]


def test_content_does_not_depend_on_timing():
    run_a, _, _ = _run()
    run_b, _, _ = _run(stall={"frame": 10, "ms": 100.0})
    _, _, pose_a, pos_a = ring_rows(run_a)
    _, _, pose_b, pos_b = ring_rows(run_b)
    assert run_b.dropped > 0
    assert np.array_equal(pose_a, pose_b) and np.array_equal(pos_a, pos_b)


def test_photodiode_patch_alternates_per_presented_frame():
    loop, runs, target, device, clock = make_rig()
    target.keep_poses = True
    loop.submit("start", {"seconds": 0.2})
    loop.submit("stall", {"frame": 5, "ms": 30})
    loop.run()
    patches = [p for kind, p in target.draws if kind == "pigeon"]
    assert all(a != b for a, b in zip(patches, patches[1:]))
    assert len(patches) == runs[0].presented


def test_model_spikes_cost_bounded_drops_and_the_next_frame_is_shown():
    from helpers.loop import WalkModel

    class SpikyModel(WalkModel):
        """Steps cost 0.3 periods of fake time; every 25th costs 6 periods."""

        n = 0

        def step_generate(self, out):
            super().step_generate(out)
            self.n += 1
            clock.advance(int((6.0 if self.n % 25 == 0 else 0.3) * PERIOD_NS))

    from controller.clock import FakeClock
    clock = FakeClock()
    run, device, _ = _run(seconds=2.0, model=SpikyModel(), clock=clock)
    times, flags, _, _ = ring_rows(run)
    dropped = flags[:, COL_DROPPED] == 1
    assert len(times) == 240 and dropped.any()
    starts = np.flatnonzero(dropped & ~np.r_[False, dropped[:-1]])
    ends = np.flatnonzero(dropped & ~np.r_[dropped[1:], False])
    assert np.all(ends - starts + 1 <= 7)  # a 6-period spike costs at most ~6 slots (+ catch-up)
    assert not dropped[np.minimum(ends + 1, 239)].any()  # the slot after every batch is shown
    assert (~dropped).sum() >= 0.7 * 240 and device.count == (~dropped).sum()
