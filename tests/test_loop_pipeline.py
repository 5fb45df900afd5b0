"""The pipelined loop (render_ahead K >= 1) on a fake clock: on time, exact drops, same content as serial."""

import numpy as np
import pytest

from controller.records import COL_DROP_REASON, COL_DROPPED, COL_FRAME, COL_PRESENTED, COL_SCHEDULED, DropReason
from helpers.loop import make_pipelined_rig, make_rig, ring_rows

PERIOD_NS = 8_333_333  # 1/120 s, floor


def _run_pipelined(seconds=0.5, stall=None, commands=(), **kw):
    loop, runs, target, device, clock, content = make_pipelined_rig(**kw)
    target.keep_poses = True
    loop.submit("start", {"seconds": seconds, "seed": 3})
    if stall is not None:
        loop.submit("stall", stall)
    for at_frame, name, args in commands:
        while loop.run_ is None or loop.run_.k < at_frame:
            loop.step()
        loop.submit(name, args)
    loop.run()
    return runs[0], target, device, loop


def _run_serial(seconds=0.5, commands=()):
    loop, runs, target, device, clock = make_rig()
    loop.submit("start", {"seconds": seconds, "seed": 3})
    for at_frame, name, args in commands:
        while loop.run_ is None or loop.run_.k < at_frame:
            loop.step()
        loop.submit(name, args)
    loop.run()
    return runs[0], loop


@pytest.mark.parametrize("ahead", [1, 2, 3])
def test_every_frame_presented_at_its_deadline_and_pulsed(ahead):
    run, target, device, loop = _run_pipelined(render_ahead=ahead)
    times, flags, _, _ = ring_rows(run)
    assert len(times) == 60 and run.dropped == 0 and loop.state == "shutdown"
    assert np.array_equal(times[:, COL_PRESENTED], times[:, COL_SCHEDULED])  # fake clock: exactly on time
    assert np.array_equal(device.pulses[:device.count], np.arange(60))
    assert [s for s, _, _ in target.presented] == list(range(60))
    patches = [p for _, p, _ in target.presented]
    assert all(a != b for a, b in zip(patches, patches[1:]))  # alternates per presented frame


def test_same_content_as_the_serial_loop():
    run_p, target, _, _ = _run_pipelined(seconds=1.0)
    run_s, _ = _run_serial(seconds=1.0)
    _, _, pose_p, pos_p = ring_rows(run_p)
    _, _, pose_s, pos_s = ring_rows(run_s)
    assert pose_p.tobytes() == pose_s.tobytes() and pos_p.tobytes() == pos_s.tobytes()
    shown = np.array([pos for _, _, pos in target.presented])
    assert shown.tobytes() == pos_s.tobytes()  # what was drawn for each slot is that slot's pose


def test_a_frame_not_finished_at_its_deadline_is_a_logged_drop_without_pulse():
    slow = {20: 30 * PERIOD_NS}  # slot 20's frame takes 30 periods to rasterise
    loop, runs, target, device, clock, _ = make_pipelined_rig()
    target.raster_ns_for = lambda slot: slow.get(slot, 2_000_000)
    loop.submit("start", {"seconds": 0.5, "seed": 3})
    loop.run()
    times, flags, _, _ = ring_rows(runs[0])
    dropped = times[flags[:, COL_DROPPED] == 1, COL_FRAME].tolist()
    assert dropped == [20]
    assert flags[20, COL_DROP_REASON] == DropReason.NOT_RENDERED and times[20, COL_PRESENTED] == -1
    assert 20 not in device.pulses[:device.count].tolist() and device.count == 59
    assert np.array_equal(times[21:, COL_PRESENTED], times[21:, COL_SCHEDULED])  # the rest on time


def test_stall_drops_exactly_the_missed_slots_and_content_is_unchanged():
    stall_ms = 5.3 * 1000 / 120  # as in the serial test: slots 11..14 missed, 15 shown
    run, target, device, _ = _run_pipelined(stall={"frame": 10, "ms": stall_ms})
    times, flags, pose, _ = ring_rows(run)
    dropped = times[flags[:, COL_DROPPED] == 1, COL_FRAME].tolist()
    assert dropped == [11, 12, 13, 14]
    assert all(flags[k, COL_DROP_REASON] == DropReason.MISSED for k in dropped)
    assert 15 in device.pulses[:device.count] and 11 not in device.pulses[:device.count]
    reference, _ = _run_serial()
    assert pose.tobytes() == ring_rows(reference)[2].tobytes()  # the content of every slot, drops included


def test_content_behind_is_a_no_content_drop_and_the_loop_recovers():
    from controller.content_ring import InlineContent

    class LaggingContent(InlineContent):
        """Computes nothing while the fake clock is in [pause_from, pause_to) (a content process behind)."""

        pause_from = pause_to = 0

        def fill(self, next_slot):
            if not self.pause_from <= self.clock.t_ns < self.pause_to:
                super().fill(next_slot)

    loop, runs, target, device, clock, content = make_pipelined_rig()
    content.__class__ = LaggingContent
    loop.submit("start", {"seconds": 1.0, "seed": 3})
    loop.step()
    t0 = runs[0].schedule.t0_ns
    content.pause_from, content.pause_to = t0 + 10 * PERIOD_NS, t0 + 40 * PERIOD_NS
    loop.run()
    times, flags, pose, _ = ring_rows(runs[0])
    dropped = flags[:, COL_DROPPED] == 1
    reasons = set(flags[dropped, COL_DROP_REASON].tolist())
    assert DropReason.NO_CONTENT in reasons and reasons <= {DropReason.NO_CONTENT, DropReason.NOT_RENDERED}
    assert len(times) == 120 and not dropped[-60:].any()  # it recovers
    assert device.count == 120 - runs[0].dropped
    reference, _ = _run_serial(seconds=1.0)
    assert pose.tobytes() == ring_rows(reference)[2].tobytes()  # dropped slots' content logged exactly


def test_mode_change_applies_at_the_logged_slot_like_replay():
    commands = [(30, "mode", {"mode": "hold"}), (50, "mode", {"mode": "generate", "seed": 9})]
    loop, runs, target, device, clock, content = make_pipelined_rig()
    replies = []
    loop.submit("start", {"seconds": 1.0, "seed": 3})
    for at_frame, name, args in commands:
        while loop.run_ is None or loop.run_.k < at_frame:
            loop.step()
        loop.submit(name, args, replies.append)
    loop.run()
    assert [r["ok"] for r in replies] == [True, True]
    applied = [r["frame"] for r in replies]
    assert applied[0] > 30 and applied[1] > 50  # applied ahead, at the slot the content reached
    # the same changes at the same slots in the serial loop give the same frames
    serial_cmds = [(applied[0], "mode", {"mode": "hold"}), (applied[1], "mode", {"mode": "generate", "seed": 9})]
    run_s, _ = _run_serial(seconds=1.0, commands=serial_cmds)
    assert ring_rows(runs[0])[2].tobytes() == ring_rows(run_s)[2].tobytes()


def test_a_failing_mode_command_keeps_the_session_running():
    loop, runs, target, device, clock, content = make_pipelined_rig()
    replies = []
    loop.submit("start", {"seconds": 0.3, "seed": 3})
    loop.step()
    loop.submit("mode", {"mode": "playback", "trial": "/nonexistent/trial.npz"}, replies.append)
    loop.run()
    assert replies and not replies[0]["ok"] and replies[0].get("hint")
    assert runs[0].k == 36 and runs[0].dropped == 0


def test_pipelined_steady_state_allocates_nothing():
    import gc
    import tracemalloc
    loop, runs, target, device, clock, content = make_pipelined_rig()
    loop.submit("start", {"seed": 1})
    for _ in range(300):
        loop.step()
    gc.collect()
    gc.disable()
    try:
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(1200):
            loop.step()
        growth = tracemalloc.get_traced_memory()[0] - before
        tracemalloc.stop()
    finally:
        gc.enable()
    assert runs[0].k == 1500 and runs[0].dropped == 0
    assert growth < 4096, growth
