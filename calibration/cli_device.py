"""``vpigeon calibrate latency`` and ``vpigeon calibrate clock``: the steps that need the sync device."""

from __future__ import annotations

import time

import numpy as np

from calibration.cli_common import CalibrationContext
from vpigeon.errors import CalibrationError

__all__ = ["host_to_device_us", "open_client", "run_clock", "run_latency"]

_CLOCK_READY_TIMEOUT_S = 5.0


def open_client(url: str, ping_interval_s: float):
    """An opened ``SyncClient`` whose clock sync has at least one PONG."""
    from firmware_bridge.host import SyncClient

    client = SyncClient(url, ping_interval_s=ping_interval_s).open()
    deadline = time.monotonic() + _CLOCK_READY_TIMEOUT_S
    while not client.clock_sync.ready and time.monotonic() < deadline:
        time.sleep(0.01)
    if not client.clock_sync.ready:
        client.close()
        raise CalibrationError(f"clock: no PONG from {url} within {_CLOCK_READY_TIMEOUT_S} s",
                               hint="check the device firmware answers PING (`vpigeon device info`)")
    return client


def host_to_device_us(sync):
    """Map host ns to device µs with a ``ClockSync``'s current fit; returns a vectorised callable."""
    def convert(host_ns: np.ndarray) -> np.ndarray:
        host = np.asarray(host_ns, dtype=np.int64)
        return np.array([(int(h) + sync.offset_ns(int(h))) / 1000.0 for h in host.ravel()]).reshape(host.shape)

    return convert


def _open_target(ctx: CalibrationContext):
    """The rig's own render target and clock for this config (headless or window)."""
    from controller.clock import MonotonicClock, VsyncClock
    from controller.parts import open_target

    window = ctx.cfg.display.target == "window"
    clock = VsyncClock() if window else MonotonicClock(ctx.cfg.loop.spin_us * 1000)
    return open_target(ctx.cfg, clock), clock


def run_latency(args, ctx: CalibrationContext) -> int:
    from calibration.calfile import update_section
    from calibration.latency import FlashPlan, analyse_recording, record_flashes

    plan = FlashPlan(flashes=max(args.frames // max(args.flash_every, 1), 0), flash_every=args.flash_every)
    target, clock = _open_target(ctx)
    try:
        refresh_hz = float(getattr(target, "refresh_hz", 0) or args.refresh_hz or ctx.cfg.display.refresh_hz)
        client = open_client(ctx.url, ping_interval_s=0.1)
        try:
            recording = record_flashes(target, client, clock, plan, refresh_hz)
            sync = client.clock_sync
            result = analyse_recording(recording, refresh_hz, plan.flash_every, host_to_device_us(sync),
                                       sync.uncertainty_ns / 1000.0, ctx.url)
        finally:
            client.close()
    finally:
        target.close()
    update_section(ctx.cal_file, "latency", result.to_dict(), ctx.monitor, ctx.resolution_px,
                   allow_mismatch=ctx.allow_mismatch)
    for line in describe_latency(result):
        print(line)
    print(f"stored in {ctx.cal_file}")
    return 0


def describe_latency(result) -> list[str]:
    """Human-readable summary of a :class:`LatencyCalibration`."""
    lines = [f"{result.matched} of {result.flashes} flashes seen at {result.refresh_hz:g} Hz; "
             f"{result.extra_edges} unmatched edges"]
    for name, stats in (("edge - pulse", result.edge_minus_pulse_us), ("edge - present", result.edge_minus_present_us),
                        ("flash length", result.flash_duration_us)):
        if stats is not None:
            lines.append(f"{name:>14}: median {stats.median / 1000:.3f} ms, MAD-sigma {stats.mad_sigma / 1000:.3f} ms, "
                         f"trimmed mean {stats.trimmed_mean / 1000:.3f} ms, p5..p95 {stats.p05 / 1000:.3f}.."
                         f"{stats.p95 / 1000:.3f} ms, {stats.n_outliers} outliers of {stats.n}")
    lines.append(f"display latency {result.display_latency_ms():.3f} ms "
                 f"(clock mapping ± {result.clock_uncertainty_us / 1000:.3f} ms)")
    return lines


def run_clock(args, ctx: CalibrationContext) -> int:
    from calibration.calfile import update_section
    from calibration.clock import measure_clock
    from controller.clock import MonotonicClock

    ping_interval_s = max(args.seconds / 50.0, 0.01)
    client = open_client(ctx.url, ping_interval_s)
    try:
        report = measure_clock(client, MonotonicClock(), args.seconds, ping_interval_s, ctx.url)
    finally:
        client.close()
    update_section(ctx.cal_file, "clock", report.to_dict(), ctx.monitor, ctx.resolution_px,
                   allow_mismatch=ctx.allow_mismatch)
    print("\n".join(report.lines()))
    print(f"stored in {ctx.cal_file}")
    return 0
