"""The tracking input: seqlock buffer, sample screening, sim:// schedules, the tracker process, bad input."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from controller.tracking.buffer import SampleBuffer, buffer_nbytes
from controller.tracking.poses import RigidTransform, heading_of, quat_from_rotmat, rotmat_from_quat
from controller.tracking.proc import TrackerProcess
from controller.tracking.screen import SampleScreen
from controller.tracking.sim import SimSource
from controller.tracking.source import RawSample, open_source
from vpigeon.errors import TrackingError


def _settings(url, **kw):
    return {"url": url, "units": "mm", "quaternion": "wxyz", "max_speed_mm_s": 3000.0, "jump_floor_mm": 30.0,
            "connect_timeout_s": 5.0, "min_rate_hz": 100.0, "max_rate_hz": 500.0,
            "rotation": np.eye(3).tolist(), "translation_mm": [0.0, 0.0, 0.0], **kw}


def _poll(predicate, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


# -- the seqlock ---------------------------------------------------------------------------
def test_buffer_starts_empty_and_returns_the_newest_sample():
    buf = SampleBuffer(bytearray(buffer_nbytes()))
    ints, pose = np.zeros(3, np.int64), np.zeros(7)
    assert buf.read_into(ints, pose) == 0
    buf.publish(5, 100, 150, np.arange(7.0))
    buf.publish(6, 200, 250, np.arange(7.0) + 1)
    assert buf.read_into(ints, pose) == 2
    assert ints.tolist() == [6, 200, 250] and pose.tolist() == (np.arange(7.0) + 1).tolist()
    buf.header[0] += 1  # a write in progress that never ends: the reader gives up, never blocks
    assert buf.read_into(ints, pose) == -1


def test_a_reader_never_sees_a_torn_sample_while_another_process_writes():
    """Writer process: every value of sample n is n; the reader checks each copy is one sample."""
    import mmap
    fd = os.memfd_create("test-seqlock")
    os.ftruncate(fd, buffer_nbytes())
    buf = SampleBuffer(mmap.mmap(fd, buffer_nbytes()))
    code = textwrap.dedent(f"""
        import mmap, numpy as np
        from controller.tracking.buffer import SampleBuffer, buffer_nbytes
        b = SampleBuffer(mmap.mmap({fd}, buffer_nbytes()))
        p = np.zeros(7)
        for n in range(1, 200001):
            p[:] = n
            b.publish(n, n, n, p)
    """)
    writer = subprocess.Popen([sys.executable, "-c", code], pass_fds=(fd,))
    ints, pose = np.zeros(3, np.int64), np.zeros(7)
    reads = 0
    try:
        while writer.poll() is None or reads == 0:
            seq = buf.read_into(ints, pose)
            if seq > 0:
                reads += 1
                assert np.all(pose == pose[0]) and np.all(ints == ints[0]) and pose[0] == ints[0] == seq
    finally:
        writer.wait(60)
        os.close(fd)
    assert writer.returncode == 0 and reads > 0


# -- screening -------------------------------------------------------------------------------
def _sample(i, t_ms, x=0.0, values=None):
    v = np.array([x, 0.0, 100.0, 1.0, 0.0, 0.0, 0.0]) if values is None else np.asarray(values, float)
    return RawSample(i, int(t_ms * 1e6), int(t_ms * 1e6) + 1000, v)


def test_screen_rejects_nan_jumps_backwards_clock_and_wrong_shape():
    s = SampleScreen(RigidTransform.identity(), max_speed_mm_s=1000.0, jump_floor_mm=10.0)
    assert s.check(_sample(0, 0)) is None
    assert s.check(_sample(1, 5, values=[math.nan, 0, 100, 1, 0, 0, 0])) == "rejected_nan"
    assert s.check(_sample(1, 5, values=[0, 0, 100, 0, 0, 0, 0])) == "rejected_nan"  # no quaternion
    assert s.check(_sample(1, 5, values=[0, 0, 100])) == "rejected_shape"
    assert s.check(_sample(1, 5, x=200.0)) == "rejected_jump"  # a marker swap: 200 mm in 5 ms
    assert s.check(_sample(1, 5, x=12.0)) is None  # 12 mm in 5 ms: within 10 mm + 1000 mm/s
    assert s.check(_sample(2, 4, x=12.0)) == "rejected_backwards"
    assert s.check(_sample(3, 5, x=12.0)) == "rejected_backwards"  # a repeated capture time
    assert s.check(_sample(4, 400, x=200.0)) is None  # a real move after an occlusion: allowed again


def test_screen_converts_units_quaternion_order_and_maps_to_the_world():
    yaw = math.radians(30)
    R = rotmat_from_quat([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    s = SampleScreen(RigidTransform(R, [10.0, 20.0, 0.0]), units="m", quaternion="xyzw")
    assert s.check(_sample(0, 0, values=[0.1, 0.0, 0.05, 0.0, 0.0, 0.0, 1.0])) is None
    assert np.allclose(s.world[:3], [10 + 100 * math.cos(yaw), 20 + 100 * math.sin(yaw), 50.0])
    assert heading_of(*s.world[3:]) == pytest.approx(yaw)


def test_quaternion_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        assert np.allclose(quat_from_rotmat(rotmat_from_quat(q)), q, atol=1e-9)


# -- sim:// schedules --------------------------------------------------------------------------
def test_sim_schedule_has_the_rate_latency_jitter_and_dropouts_asked_for():
    src = SimSource("sim://circle?rate_hz=250&latency_ms=5&jitter_ms=1&dropout=0.1&seed=4")
    samples = src.schedule(5000)
    device = np.array([s.device_ns for s in samples])
    arrival = np.array([s.receive_ns for s in samples])
    dropped = np.array([s.values is None for s in samples])
    assert np.allclose(np.diff(device), 4e6, atol=1)  # 250 Hz capture grid
    delay_ms = (arrival - device) / 1e6
    assert delay_ms.min() >= 5.0 and abs(np.median(delay_ms) - 5.0 - 0.674) < 0.1  # half-normal, sigma 1 ms
    assert np.all(np.diff(arrival) >= 0)  # arrives in order
    assert 0.08 < dropped.mean() < 0.12
    again = SimSource("sim://circle?rate_hz=250&latency_ms=5&jitter_ms=1&dropout=0.1&seed=4").schedule(5000)
    assert [s.receive_ns for s in again] == arrival.tolist()  # deterministic per seed


def test_sim_circle_walks_the_circle_along_its_tangent():
    src = SimSource("sim://circle?radius_mm=300&period_s=8&center_mm=100,0")
    pos, q = src.path.pose(2.0)  # a quarter turn
    assert np.allclose(pos[:2], [100.0, 300.0], atol=1e-9)
    assert heading_of(*q) == pytest.approx(math.pi, abs=1e-9)  # counter-clockwise: facing -x at the top


def test_sim_replays_a_container_as_a_live_bird(tmp_path):
    from model_export.cli_data import main as data_main  # the test makes the trial; the rig only reads it
    trial = tmp_path / "walk.npz"
    assert data_main(["synth", "--frames", "600", "--seed", "2", "--out", str(trial)]) == 0
    samples = SimSource(f"sim://{trial}?rate_hz=120&center_mm=0,0").schedule(240)
    xy = np.array([s.values[:2] for s in samples])
    assert np.all(np.isfinite(xy)) and np.linalg.norm(xy.mean(axis=0)) < 400
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert 0.2 < np.median(step) < 5.0  # a pigeon's walking speed at 120 Hz (mm per sample)


@pytest.mark.parametrize("url, words", [
    ("udp://host:1", "unknown scheme"),
    ("sim://spiral", "unknown sim:// tracker"),
    ("sim://circle?rate_hz=50", "outside 100..500"),
    ("sim://circle?latency_ms=x", "not a number"),
    ("sim:///nonexistent/trial.npz", "cannot replay it"),
])
def test_bad_urls_are_clear_errors(url, words):
    with pytest.raises(TrackingError, match=words):
        src = open_source(url)
        src.open(1.0)


# -- the tracker process -----------------------------------------------------------------------
def test_tracker_process_publishes_screened_samples_and_counts_rejections():
    url = "sim://circle?rate_hz=250&latency_ms=1&jitter_ms=0.2&nan=0.05&swap=0.05&backwards=0.05&dropout=0.05"
    tracker = TrackerProcess(_settings(url))
    try:
        assert tracker.info["channels"] == 7 and tracker.info["rate_hz"] == 250.0
        _poll(lambda: tracker.counters()["received"] >= 400)
        c = tracker.counters()
        assert c["connected"] == 1 and c["writer_pid"] == tracker.proc.pid
        assert c["rejected_nan"] > 0 and c["rejected_jump"] > 0 and c["rejected_backwards"] > 0
        assert c["source_gaps"] > 0
        ints, pose = np.zeros(3, np.int64), np.zeros(7)
        assert tracker.buffer.read_into(ints, pose) > 0
        assert abs(math.hypot(pose[0], pose[1]) - 300.0) < 1e-6  # on the circle: no swapped pose passed
        assert ints[2] >= ints[1]  # received after it was captured
    finally:
        tracker.close()
    assert tracker.proc.returncode == 0


@pytest.mark.parametrize("url, words", [
    ("sim://circle?channels=5", "has 5 channels"),
    ("lsl://no-such-stream-vpigeon?timeout_s=0.3", "no LSL stream named"),
])
def test_tracker_refuses_streams_it_cannot_use(url, words):
    with pytest.raises(TrackingError, match=words) as info:
        TrackerProcess(_settings(url))
    assert info.value.hint


def test_tracker_refuses_a_rate_outside_the_configured_range():
    with pytest.raises(TrackingError, match="nominal rate is 250 Hz"):
        TrackerProcess(_settings("sim://circle?rate_hz=250", max_rate_hz=200.0))


# -- a real LSL stream (a local outlet in another process) --------------------------------------
class LslServer:
    """``python -m controller.tracking.lsl_serve NAME URL`` in a subprocess, ready once it says so."""

    def __init__(self, name, url, *args):
        self.proc = subprocess.Popen([sys.executable, "-m", "controller.tracking.lsl_serve", name, url, *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert self.proc.stdout.readline().strip() == "ready"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.proc.kill()
        self.proc.wait(10)


def _lsl_name(tag):
    return f"vpigeon-test-{tag}-{os.getpid()}"


def test_lsl_stream_delivers_samples_with_capture_times_on_the_host_clock():
    name = _lsl_name("ok")
    with LslServer(name, "sim://circle?rate_hz=200&latency_ms=3&jitter_ms=0.5"):
        tracker = TrackerProcess(_settings(f"lsl://{name}?type=MoCap"))
        try:
            assert tracker.info["source"] == "lsl" and tracker.info["channels"] == 7
            assert tracker.info["rate_hz"] == 200.0
            _poll(lambda: tracker.counters()["accepted"] >= 100)
            ints, pose = np.zeros(3, np.int64), np.zeros(7)
            assert tracker.buffer.read_into(ints, pose) > 0
            delay_ms = (ints[2] - ints[1]) / 1e6  # receive - capture, both host monotonic
            assert 3.0 <= delay_ms < 1000.0  # at least the sim's 3 ms latency, and the same clock
            assert abs(math.hypot(pose[0], pose[1]) - 300.0) < 1e-6
            assert tracker.counters()["rejected_backwards"] == 0
        finally:
            tracker.close()


@pytest.mark.parametrize("url, args, words", [
    ("sim://circle?channels=6", (), "has 6 channels"),
    ("sim://circle?rate_hz=200", ("--nominal-rate", "60"), "nominal rate is 60 Hz"),
])
def test_lsl_stream_with_the_wrong_channel_count_or_rate_is_refused(url, args, words):
    name = _lsl_name("bad")
    with LslServer(name, url, *args):
        with pytest.raises(TrackingError, match=words):
            TrackerProcess(_settings(f"lsl://{name}"))


def test_lsl_clock_going_backwards_and_nan_poses_are_counted_rejections():
    name = _lsl_name("faults")
    with LslServer(name, "sim://circle?rate_hz=250&backwards=0.1&nan=0.1&seed=3"):
        tracker = TrackerProcess(_settings(f"lsl://{name}"))
        try:
            _poll(lambda: tracker.counters()["received"] >= 300)
            c = tracker.counters()
            assert c["rejected_backwards"] > 0 and c["rejected_nan"] > 0
            assert c["accepted"] + c["rejected_backwards"] + c["rejected_nan"] + c["rejected_jump"] == c["received"]
        finally:
            tracker.close()
