"""Clock report: offset and drift against the sim:// device's own clock, with stated uncertainty."""

from __future__ import annotations

import math

import pytest

from calibration.clock import ClockReport, clock_report
from firmware_bridge.clocksync import ClockSync, PingSample
from vpigeon.errors import CalibrationError


def synthetic_sync(drift_ppm, offset_us=7_000_000, n=60, interval_ns=100_000_000, rtt_ns=200_000):
    """ClockSync fed by an ideal symmetric link: device_us = offset + host_us * (1 + drift)."""
    sync = ClockSync()
    for i in range(n):
        h0 = 10**9 + i * interval_ns
        mid = h0 + rtt_ns // 2
        t1 = int(offset_us + mid / 1000 * (1 + drift_ppm * 1e-6))
        sync.add(PingSample(h0, t1, t1, h0 + rtt_ns))
    return sync, h0 + rtt_ns


@pytest.mark.parametrize("drift_ppm", [0.5, 150.0, -40.0])
def test_report_of_an_ideal_link_recovers_offset_and_drift(drift_ppm):
    sync, now = synthetic_sync(drift_ppm)
    report = clock_report(sync, now, span_s=5.9, url="test")
    truth_offset_us = 7_000_000 + now / 1000 * drift_ppm * 1e-6
    assert report.drift_fitted
    assert abs(report.offset_us - truth_offset_us) <= report.offset_uncertainty_us
    assert abs(report.drift_ppm - drift_ppm) <= max(report.drift_uncertainty_ppm, 0.5)
    assert report.min_rtt_us == pytest.approx(200.0)
    assert ClockReport(**report.to_dict()) == report
    assert any("ppm" in line for line in report.lines())


def test_short_span_says_drift_not_fitted_and_no_samples_is_an_error():
    sync, now = synthetic_sync(100.0, n=5, interval_ns=10_000_000)
    report = clock_report(sync, now, span_s=0.05)
    assert not report.drift_fitted and math.isinf(report.drift_uncertainty_ppm)
    assert "not fitted" in "\n".join(report.lines())
    with pytest.raises(CalibrationError, match="no PING/PONG"):
        clock_report(ClockSync(), now, 1.0, "sim://")


@pytest.mark.timing_sensitive
def test_measured_clock_of_the_sim_device_matches_its_truth():
    """Real SyncClient threads on sim:// with a drifting, offset device clock and a jittery link.

    What holds on any machine: a fitted report whose offset is the device's (123 s off, in
    µs, the right sign) to well within a frame. Whether the error stays inside the report's
    own stated uncertainty, and the drift inside 3 sigma, depends on the threads being
    scheduled promptly: on a loaded machine (load 12) the error was 2.0 ms against a stated
    0.96 ms. That figure is `vpigeon bench timing` (clock-report check).
    """
    from calibration.cli_device import open_client
    from calibration.clock import measure_clock
    from controller.clock import MonotonicClock

    url = "sim://?offset_us=123456789&drift_ppm=250&latency_us=200&jitter_us=50"
    client = open_client(url, ping_interval_s=0.05)
    try:
        report = measure_clock(client, MonotonicClock(), 2.6, 0.05, url)
        device = client.transport.device
        truth_us = device.device_us(report.host_ns) - report.host_ns / 1000.0
    finally:
        client.close()
    assert report.drift_fitted and report.samples >= 3
    assert abs(report.offset_us - truth_us) < 8_333  # < one 120 Hz frame; the offset itself is ~1.8e9 µs
    assert math.isfinite(report.drift_ppm) and 0 < report.drift_uncertainty_ppm < math.inf
    assert report.min_rtt_us > 0 and report.offset_uncertainty_us > 0
