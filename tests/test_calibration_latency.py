"""Photodiode latency: robust stats, edge matching, and the whole path through sim:// + headless rendering."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.latency import FlashPlan, LatencyRecording, analyse_recording, flash_pattern, record_flashes
from calibration.latency_result import LatencyCalibration
from calibration.robust import robust_stats
from conftest import require_egl
from vpigeon.errors import CalibrationError

REFRESH_HZ = 120.0
PERIOD_NS = int(1e9 / REFRESH_HZ)
OFFSET_US = 5_000_000_000  # device clock - host clock


def synthetic_recording(latency_us, plan=FlashPlan(flashes=40, flash_every=6), pulse_lag_us=300.0,
                        drop=(), extra_at_us=(), seed=0):
    """A run as an ideal device would stamp it: per-flash latencies, device = host/1000 + OFFSET_US."""
    pattern = flash_pattern(plan)
    present_ns = 10**9 + np.arange(pattern.size, dtype=np.int64) * PERIOD_NS
    def dev(host_ns, delay_us):  # device µs, rounded to the nearest µs like a real timer capture
        return int(round(host_ns / 1000.0 + OFFSET_US + delay_us))

    acks = {i: dev(present_ns[i], pulse_lag_us) for i in range(pattern.size)}
    onsets = np.flatnonzero(pattern & ~np.r_[False, pattern[:-1]])
    lat = np.broadcast_to(np.asarray(latency_us, float), onsets.shape)
    edges = []
    for k, (i, delay) in enumerate(zip(onsets, lat)):
        if k in drop:
            continue
        edges.append((1, dev(present_ns[i], delay)))
        edges.append((0, dev(present_ns[i + plan.flash_frames], delay)))
    edges += [(1, dev(present_ns[0], t)) for t in extra_at_us]
    return LatencyRecording(pattern, present_ns, acks, np.array(edges, np.int64).reshape(-1, 2)), onsets


def to_device(host_ns):
    return np.asarray(host_ns, float) / 1000.0 + OFFSET_US


def test_robust_stats_ignore_a_few_wild_samples():
    rng = np.random.default_rng(3)
    x = 8000.0 + rng.normal(0.0, 50.0, 200)
    x[:6] = [60000.0, 55000.0, -9000.0, 90000.0, 1e6, 33000.0]
    s = robust_stats(x)
    assert s.n == 200 and s.n_outliers == 6
    assert s.median == pytest.approx(8000.0, abs=15.0)
    assert s.mad_sigma == pytest.approx(50.0, rel=0.2)
    assert s.trimmed_mean == pytest.approx(8000.0, abs=15.0) and s.inlier_std == pytest.approx(50.0, rel=0.2)
    assert s.max == 1e6 and s.p95 < 8200.0
    with pytest.raises(CalibrationError, match="only 2 usable"):
        robust_stats([1.0, 2.0, float("nan")])


@settings(max_examples=15, deadline=None)
@given(latency_us=st.floats(-0.4 * PERIOD_NS / 1000, (6 - 0.6) * PERIOD_NS / 1000),
       jitter_us=st.floats(0.0, 500.0), seed=st.integers(0, 2**16))
def test_latency_within_the_unambiguous_range_is_recovered(latency_us, jitter_us, seed):
    rng = np.random.default_rng(seed)
    plan = FlashPlan(flashes=40, flash_every=6)
    per_flash = latency_us + np.clip(rng.normal(0.0, jitter_us, plan.flashes), -0.09 * PERIOD_NS / 1000,
                                     0.09 * PERIOD_NS / 1000)
    rec, _ = synthetic_recording(per_flash, plan)
    res = analyse_recording(rec, REFRESH_HZ, plan.flash_every, to_device)
    assert res.matched == plan.flashes and res.extra_edges == 0
    assert res.edge_minus_present_us.median == pytest.approx(np.median(per_flash), abs=1.5)
    assert res.edge_minus_pulse_us.median == pytest.approx(np.median(per_flash) - 300.0, abs=1.5)
    assert res.flash_duration_us.median == pytest.approx(PERIOD_NS / 1000, abs=2.0)


def test_missed_and_spurious_edges_are_counted_not_matched():
    plan = FlashPlan(flashes=30, flash_every=6)
    rec, _ = synthetic_recording(9000.0, plan, drop=(3, 17), extra_at_us=(-5000.0,))
    rec.edges = np.vstack([rec.edges, [[1, int(rec.edges[10, 1] + 2000)]]])  # a flicker after flash 5's edge
    res = analyse_recording(rec, REFRESH_HZ, plan.flash_every, to_device)
    assert (res.flashes, res.matched, res.extra_edges) == (30, 28, 2)
    assert res.edge_minus_present_us.median == pytest.approx(9000.0, abs=1.0)
    assert res.edge_minus_present_us.n_outliers == 0


def test_late_frames_are_outliers_that_do_not_move_the_median():
    plan = FlashPlan(flashes=40, flash_every=6)
    lat = np.full(plan.flashes, 8000.0)
    lat[[4, 9, 30]] = 8000.0 + 2.2 * PERIOD_NS / 1000  # the compositor held three frames back
    rec, _ = synthetic_recording(lat, plan)
    res = analyse_recording(rec, REFRESH_HZ, plan.flash_every, to_device)
    assert res.edge_minus_present_us.median == pytest.approx(8000.0, abs=1.0)
    assert res.edge_minus_present_us.n_outliers == 3
    assert res.edge_minus_present_us.max == pytest.approx(8000.0 + 2.2 * PERIOD_NS / 1000, abs=1.0)


def test_without_a_clock_map_only_edge_minus_pulse_is_reported():
    rec, _ = synthetic_recording(7000.0)
    res = analyse_recording(rec, REFRESH_HZ, 6, None)
    assert res.edge_minus_present_us is None
    assert res.display_latency_ms() == pytest.approx(6.7, abs=1e-3)


def test_a_blind_photodiode_and_missing_acks_are_clear_errors():
    rec, _ = synthetic_recording(7000.0)
    blind = LatencyRecording(rec.patch_on, rec.present_ns, rec.acks, np.zeros((0, 2), np.int64))
    with pytest.raises(CalibrationError, match="saw 0 of 40 flashes") as err:
        analyse_recording(blind, REFRESH_HZ, 6, to_device)
    assert "photodiode" in err.value.hint
    no_acks = LatencyRecording(rec.patch_on, rec.present_ns, {}, rec.edges)
    with pytest.raises(CalibrationError, match="no pulse ACK"):
        analyse_recording(no_acks, REFRESH_HZ, 6, None)


def test_flash_plan_validation_and_pattern():
    with pytest.raises(CalibrationError):
        FlashPlan(flashes=2)
    with pytest.raises(CalibrationError):
        FlashPlan(flash_every=3, flash_frames=3)
    pattern = flash_pattern(FlashPlan(flashes=3, flash_every=4, flash_frames=2, lead_in_frames=1))
    assert pattern.astype(int).tolist() == [0, 1, 1, 0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0]


def test_result_round_trips_through_its_dict():
    rec, _ = synthetic_recording(7000.0)
    res = analyse_recording(rec, REFRESH_HZ, 6, to_device, 12.5, "sim://")
    back = LatencyCalibration.from_dict(res.to_dict())
    assert back == res


@pytest.mark.timing_sensitive
@pytest.mark.parametrize("latency_us, jitter_us", [(8000, 0), (21000, 600)])
def test_whole_path_recovers_the_simulated_display_latency(latency_us, jitter_us):
    """Headless render target + SyncClient on sim:// (real protocol, threads, clock sync), real time.

    The recovered latency must be within the jitter's standard error plus the clock map's
    *actual* error at the flashes (the sim device knows its true clock). That the map's
    actual error stays within its stated uncertainty depends on the link threads being
    scheduled promptly: `vpigeon bench timing` checks it.
    """
    require_egl()
    from calibration.cli_device import host_to_device_us, open_client
    from calibration.latency import record_flashes
    from controller.clock import MonotonicClock
    from controller.render.headless import HeadlessTarget

    clock = MonotonicClock()
    url = f"sim://?display_latency_us={latency_us}&display_jitter_us={jitter_us}&drift_ppm=30&seed=4"
    plan = FlashPlan(flashes=40, flash_every=4, lead_in_frames=8)
    refresh_hz = 100.0  # flash_every / refresh = 40 ms of unambiguous range
    client = open_client(url, ping_interval_s=0.05)
    try:
        with HeadlessTarget((96, 64), clock=clock) as target:
            rec = record_flashes(target, client, clock, plan, refresh_hz)
        sync = client.clock_sync
        to_device = host_to_device_us(sync)
        res = analyse_recording(rec, refresh_hz, plan.flash_every, to_device, sync.uncertainty_ns / 1000.0, url)
        device = client.transport.device
        pins = {p.frame_id: p.start_us for p in device.pin_log}
    finally:
        client.close()
    assert res.matched == plan.flashes and res.extra_edges == 0
    onsets = np.flatnonzero(rec.patch_on & ~np.r_[False, rec.patch_on[:-1]])
    at = rec.present_ns[onsets]
    map_error_us = np.max(np.abs(to_device(at) - np.array([device.device_us(int(t)) for t in at])))
    # tolerance: 3 standard errors of a median of 40 jittered samples + the clock map's actual error + 50 µs
    tolerance_us = 3 * 1.2533 * jitter_us / np.sqrt(plan.flashes) + map_error_us + 50.0
    assert abs(res.edge_minus_present_us.median - latency_us) <= tolerance_us
    # the pulse stamps are the device's own pin edges: edge - pulse agrees with them exactly
    assert all(rec.acks[int(i)] == pins[int(i)] for i in onsets)


class _StallingTarget:
    """A render target whose present() takes 35 ms once (a stall), on a FakeClock."""

    size_px = (8, 8)

    def __init__(self, clock, stall_frame):
        self.clock, self.stall_frame, self.frames = clock, stall_frame, 0

    def draw_blank(self, photodiode_on):
        pass

    def present(self):
        self.frames += 1
        if self.frames == self.stall_frame:
            self.clock.advance(35_000_000)
        return self.clock.now_ns()


class _RecordingDevice:
    def __init__(self):
        self.sent = []

    def send_pulse(self, frame_id, presented_ns=-1):
        self.sent.append(frame_id)

    def drain_acks(self):
        return []

    def drain_photodiode(self):
        return []


def test_a_stall_shifts_the_schedule_instead_of_bunching_frames():
    from controller.clock import FakeClock

    clock = FakeClock()
    plan = FlashPlan(flashes=5, flash_every=4, lead_in_frames=2)
    device = _RecordingDevice()
    rec = record_flashes(_StallingTarget(clock, stall_frame=7), device, clock, plan, 100.0, settle_s=0.05)
    gaps = np.diff(rec.present_ns)
    assert gaps.min() >= 10_000_000 * 0.5 and gaps.max() >= 35_000_000
    assert device.sent == list(range(rec.patch_on.size))
