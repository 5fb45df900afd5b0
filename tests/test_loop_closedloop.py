"""Closed-loop mode in the pipelined loop on the fake clock: samples, fallback, render ahead, log, replay."""

from __future__ import annotations

import numpy as np
import pytest

from controller.records import (COL_DROPPED, COL_PRESENTED, COL_RENDER_START, COL_SCHEDULED, TCOL_READ,
                                TCOL_RECEIVE, TCOL_SEQ, TCOL_STATE, TRACK_FLOAT_COLUMNS, Mode, TrackState)
from helpers.loop import ring_rows
from helpers.tracking import LOST_AFTER_NS, make_closedloop_rig

PERIOD_NS = 8_333_333


def _run(seconds=1.0, start=None, pause=None, commands=(), **kw):
    loop, runs, target, device, clock, content, buffer = make_closedloop_rig(**kw)
    target.keep_poses = True
    replies = []
    loop.submit("start", {"seconds": seconds, "seed": 3, **(start or {"mode": "closedloop"})}, replies.append)
    loop.step()
    if pause is not None:
        t0 = runs[0].schedule.t0_ns
        buffer.pause(t0 + pause[0] * PERIOD_NS, t0 + pause[1] * PERIOD_NS)
    for at_frame, name, args in commands:
        while loop.run_ is not None and loop.run_.k < at_frame:
            loop.step()
        loop.submit(name, args, replies.append)
    loop.run()
    run = runs[0]
    n = run.ring.written
    return run, run.ring.track_int[:n].copy(), run.ring.track_float[:n].copy(), replies, target


def test_closed_loop_frames_are_all_presented_on_time_and_use_the_newest_sample():
    run, ti, tf, replies, _ = _run()
    times, flags, _, _ = ring_rows(run)
    assert replies[0]["ok"] and run.dropped == 0 and len(times) == 120
    assert np.array_equal(times[:, COL_PRESENTED], times[:, COL_SCHEDULED])
    assert ti[0, TCOL_STATE] == TrackState.NO_SAMPLE  # slot 0 is computed before the first sample arrives
    assert np.all(ti[1:, TCOL_STATE] == TrackState.TRACKING)
    # the newest sample at read time: received before the read, and the next one not yet (200 Hz)
    age = ti[1:, TCOL_READ] - ti[1:, TCOL_RECEIVE]
    assert np.all(age >= 0) and np.all(age < 5_000_000 + 1_000_000)
    assert np.all(np.diff(ti[1:, TCOL_SEQ]) > 0)
    assert np.all(np.abs(np.hypot(tf[1:, 0], tf[1:, 1]) - 300.0) < 1e-6)  # the circling live bird
    assert np.all(flags[:, 1] == Mode.CLOSEDLOOP)


def test_closed_loop_renders_only_its_small_render_ahead():
    run, *_ = _run(render_ahead=3, closed_render_ahead=1)
    times, _, _, _ = ring_rows(run)
    ahead_ns = times[20:, COL_SCHEDULED] - times[20:, COL_RENDER_START]
    assert ahead_ns.max() <= PERIOD_NS + 1  # drawn within one period of its deadline (K = 1), not three


def test_tracking_lost_falls_back_to_the_gait_and_resumes_when_samples_return():
    run, ti, tf, _, _ = _run(seconds=2.0, pause=(60, 140))
    state = ti[:, TCOL_STATE]
    lost = np.flatnonzero(state == TrackState.LOST)
    # the last sample before the pause arrived within 5 ms before slot 60; lost 250 ms later
    assert lost[0] == 60 + LOST_AFTER_NS // PERIOD_NS or lost[0] == 61 + LOST_AFTER_NS // PERIOD_NS
    # slot j is read at slot j-1's present: the first sample after the pause is seen by slot 142
    assert np.array_equal(lost, np.arange(lost[0], 142))
    assert np.all(state[142:] == TrackState.TRACKING)
    assert np.all(tf[lost, 7] == 0.0) and np.all(tf[lost, 8] == 1.0)  # no steering while lost
    assert run.dropped == 0


def test_a_silent_tracker_never_stalls_the_loop_and_gives_open_loop_generate():
    silent = "sim://circle?latency_ms=1000"  # nothing arrives within the session
    closed, ti, _, _, _ = _run(seconds=0.8, url=silent)
    assert closed.dropped == 0 and np.all(ti[:, TCOL_STATE] == TrackState.NO_SAMPLE)
    gen, *_ = _run(seconds=0.8, url=silent, start={"mode": "generate"})
    _, _, pose_c, pos_c = ring_rows(closed)
    _, _, pose_g, pos_g = ring_rows(gen)
    assert pose_c.tobytes() == pose_g.tobytes() and pos_c.tobytes() == pos_g.tobytes()


def test_mode_switch_into_and_out_of_closed_loop_at_the_logged_slot():
    commands = [(30, "mode", {"mode": "closedloop", "behaviour": "approach"}),
                (70, "mode", {"mode": "generate", "seed": 4})]
    run, ti, _, replies, _ = _run(start={"mode": "generate"}, commands=commands)
    assert [r["ok"] for r in replies] == [True, True, True]
    into, out = replies[1]["frame"], replies[2]["frame"]
    assert replies[1]["behaviour"] == "approach" and into >= 30 and out > 70
    state = ti[:, TCOL_STATE]
    assert np.all(state[:into] == TrackState.NONE) and np.all(state[out:] == TrackState.NONE)
    assert np.all(state[into + 1:out] == TrackState.TRACKING)
    assert np.all(ti[into:out, 1] == 2)  # "approach" is the third default behaviour


@pytest.mark.parametrize("args, words", [
    ({"mode": "closedloop", "behaviour": "dance"}, "no behaviour 'dance'"),
])
def test_bad_closed_loop_requests_are_refused_and_the_session_goes_on(args, words):
    run, _, _, replies, _ = _run(start={"mode": "generate"}, commands=[(10, "mode", args)])
    assert not replies[1]["ok"] and words in replies[1]["error"] and replies[1]["hint"]
    assert run.k == 120 and run.dropped == 0


def test_closed_loop_without_a_tracking_input_is_refused():
    from helpers.loop import make_pipelined_rig
    loop, runs, *_ = make_pipelined_rig()
    replies = []
    loop.submit("start", {"seconds": 0.1, "mode": "generate"})
    loop.step()
    loop.submit("mode", {"mode": "closedloop"}, replies.append)
    loop.step()
    assert not replies[0]["ok"] and "tracking input" in replies[0]["error"]


def test_logged_tracking_records_regenerate_the_session_exactly():
    """What replay does, without the file: a fresh engine fed the logged records gives the same frames."""
    from controller import config
    from controller.session_factory import SessionFactory
    from controller.tracking.live import LoggedTrack
    from helpers.loop import WalkModel
    run, ti, tf, replies, _ = _run(seconds=2.0, pause=(60, 140),
                                   commands=[(100, "mode", {"mode": "closedloop", "behaviour": "follow"})])
    times, flags, pose, pos = ring_rows(run)
    at = replies[1]["frame"]
    frames = np.arange(len(ti))
    cfg = config.from_dict({"tracking": {"url": "sim://circle"}})
    engine = SessionFactory(cfg, WalkModel(), None, with_log=False,
                            track=LoggedTrack(frames, ti, tf)).engine()
    engine.set_mode("closedloop", 3, None, "orient")
    for k in frames:
        if k == at:
            engine.set_mode("closedloop", 0, None, "follow")  # the mode command's seed: session.seed
        engine.advance_to_slot(k)
        assert engine.frame.tobytes() == pose[k].tobytes(), k
        assert engine.out_pos_mm.tobytes() == pos[k].tobytes(), k
        assert engine.track_float.tobytes() == tf[k].tobytes() and engine.track_int.tobytes() == ti[k].tobytes()
    assert not flags[:, COL_DROPPED].any()


def test_session_log_writes_the_tracking_table_and_fallback_events(tmp_path):
    from controller.records import FrameRing
    from controller.session_log import SessionLog
    from controller.session_read import read_events, read_tracking
    ring = FrameRing(64)
    states = [TrackState.NONE, TrackState.NO_SAMPLE, TrackState.TRACKING, TrackState.TRACKING, TrackState.LOST,
              TrackState.LOST, TrackState.TRACKING, TrackState.NONE]
    for k, state in enumerate(states):
        i = ring.slot()
        ring.times[i, 0] = k
        ring.track_int[i] = [state, 1, k, 10 * k, 10 * k + 1, 10 * k + 2]
        ring.track_float[i] = np.arange(len(TRACK_FLOAT_COLUMNS)) + k + 0.1
        ring.commit()
    log = SessionLog(tmp_path / "s.sqlite", ring, {"format": "vpigeon-session"})
    log.flush()
    log.close()
    track = read_tracking(tmp_path / "s.sqlite")
    assert track["frame_id"].tolist() == [1, 2, 3, 4, 5, 6]  # only closed-loop slots
    assert track["track_float"][0].tolist() == (np.arange(len(TRACK_FLOAT_COLUMNS)) + 1.1).tolist()  # float64
    assert track["sample_receive_ns"].tolist() == [11, 21, 31, 41, 51, 61]
    events = [(e["kind"], e["frame_id"]) for e in read_events(tmp_path / "s.sqlite")]
    assert events == [("tracking_lost", 1), ("tracking_resumed", 2), ("tracking_lost", 4),
                      ("tracking_resumed", 6)]


def test_closed_loop_slots_allocate_nothing_in_steady_state():
    """Reading samples (seqlock), steering, prefetching and the tracking records: no growth per slot."""
    import gc
    import tracemalloc
    loop, runs, target, device, clock, content, buffer = make_closedloop_rig(
        url="sim://circle?rate_hz=250&dropout=0.05&nan=0.01&swap=0.01", table={"loop": {"ring_records": 512}})
    loop.submit("start", {"seed": 1, "mode": "closedloop", "behaviour": "follow"})
    loop.apply_commands()
    for _ in range(300):
        loop.step()
        content.engine.prefetch()
    gc.collect()
    gc.disable()
    growth = []
    try:
        tracemalloc.start()
        for _ in range(3):  # the first windows absorb one-off warm-up (free lists of floats, numpy caches)
            before = tracemalloc.get_traced_memory()[0]
            for _ in range(1200):
                loop.step()
                content.engine.prefetch()
            growth.append(tracemalloc.get_traced_memory()[0] - before)
        tracemalloc.stop()
    finally:
        gc.enable()
    assert runs[0].dropped == 0 and buffer.counters()["rejected_jump"] > 0
    assert growth[-1] < 4096, growth  # a kept 16-byte object per slot would be 19 kB


def test_the_serial_loop_runs_closed_loop_too_reading_the_sample_at_its_wake_up():
    from controller import config
    from controller.clock import FakeClock
    from controller.loop import RigLoop
    from controller.session_factory import SessionFactory
    from controller.tracking.live import LiveTrack
    from helpers.loop import RecordingDevice, RecordingTarget, WalkModel
    from helpers.tracking import ScheduledBuffer
    cfg = config.from_dict({"loop": {"render_ahead": 0}, "tracking": {"url": "sim://circle"}})
    clock = FakeClock()
    track = LiveTrack(ScheduledBuffer("sim://circle?rate_hz=200", clock, clock.t_ns), LOST_AFTER_NS, clock)
    factory = SessionFactory(cfg, WalkModel(), RecordingDevice(), with_log=False, track=track)
    runs = []

    def open_session(args, now_ns):
        runs.append(factory(args, now_ns))
        return runs[-1]

    loop = RigLoop(clock, RecordingTarget(clock), factory.device, open_session, factory.resolve_mode)
    loop.submit("start", {"seconds": 0.5, "mode": "closedloop", "behaviour": "approach"})
    loop.run()
    run = runs[0]
    times, _, _, _ = ring_rows(run)
    ti = run.ring.track_int[:run.ring.written]
    assert run.dropped == 0 and np.all(ti[1:, TCOL_STATE] == TrackState.TRACKING)
    assert np.array_equal(ti[:, TCOL_READ], times[:, COL_SCHEDULED])  # read at the slot's own deadline
    assert np.all(ti[:, 1] == 2)
