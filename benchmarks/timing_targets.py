"""``vpigeon bench timing``: the timing targets that used to be asserted in tests.

Tests must hold on a loaded machine, so they check only what is true however
late a thread runs (docs/reliability: tests green under load). The figures
below depend on the host keeping up; each is measured on the real parts and
compared with its target, printed with the load average and CPU time:

==============  =========================================================  =======================================
check           what is measured                                           target (from the test it came from)
==============  =========================================================  =======================================
clock-report    sim:// clock report vs the device's true clock, 2.6 s      error <= stated uncertainty; drift
                                                                           within 3 sigma; >= 40 samples
                                                                           (test_calibration_clock)
latency-map     the same link's host->device map at 40 flashes             actual error <= 2 x stated uncertainty
                                                                           (test_calibration_latency)
session-flush   rows visible to a reader after the writer commits          <= 0.3 s at a 0.05 s interval
                                                                           (test_session_log)
simavr-clock    60 PING/PONGs with the AVR firmware in simavr              min RTT < 5 ms, uncertainty < 5 ms,
                                                                           |drift| < 2000 ppm, PONGs inside
                                                                           their round trips (test_firmware_simavr)
daemon-stall    a 400 ms stall injected into `vpigeon run`                 miss detected < 20 ms after the stalled
                                                                           frame; drop batch within 2 slots of the
                                                                           stall; watchdog every 0.1 +- 0.03 s
                                                                           (test_daemon_integration)
==============  =========================================================  =======================================

``--load N`` runs N CPU burners beside it. Exit 0; ``--strict``: exit 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.load import CpuBurners

CHECKS: dict[str, str] = {}  # name -> function name (filled by @check)


def check(name: str):
    def register(fn):
        CHECKS[name] = fn.__name__
        return fn
    return register


def _result(**targets: tuple[float, float, str]) -> dict:
    """``name=(measured, limit, "<=" | ">=")`` -> rows with ``ok``."""
    rows = {}
    for key, (value, limit, op) in targets.items():
        ok = bool(value <= limit if op == "<=" else value >= limit)
        rows[key] = {"measured": float(value), "target": f"{op} {limit:g}", "ok": ok}
    return rows


@check("clock-report")
def clock_report_check() -> dict:
    from calibration.cli_device import open_client
    from calibration.clock import measure_clock
    from controller.clock import MonotonicClock
    url = "sim://?offset_us=123456789&drift_ppm=250&latency_us=200&jitter_us=50"
    client = open_client(url, ping_interval_s=0.05)
    try:
        r = measure_clock(client, MonotonicClock(), 2.6, 0.05, url)
        truth_us = client.transport.device.device_us(r.host_ns) - r.host_ns / 1000.0
    finally:
        client.close()
    return _result(offset_error_over_uncertainty=(abs(r.offset_us - truth_us) / r.offset_uncertainty_us, 1.0, "<="),
                   drift_error_sigmas=(abs(r.drift_ppm - 250.0) / r.drift_uncertainty_ppm, 3.0, "<="),
                   samples=(r.samples, 40, ">="))


@check("latency-map")
def latency_map_check() -> dict:
    from calibration.cli_device import host_to_device_us, open_client
    url = "sim://?drift_ppm=30&latency_us=200&jitter_us=50&seed=4"
    client = open_client(url, ping_interval_s=0.05)
    try:
        t0 = time.monotonic_ns()
        time.sleep(2.0)  # the clock sync collects PINGs (a benchmark may wait on the wall clock)
        at = t0 + np.arange(40) * 40_000_000
        convert, device = host_to_device_us(client.clock_sync), client.transport.device
        error_us = np.max(np.abs(convert(at) - np.array([device.device_us(int(t)) for t in at])))
        stated_us = client.clock_sync.uncertainty_ns / 1000.0
    finally:
        client.close()
    return _result(map_error_over_uncertainty=(error_us / stated_us, 2.0, "<="))


@check("session-flush")
def session_flush_check() -> dict:
    from controller.records import COL_FRAME, FrameRing
    from controller.session_log import SessionLog
    from controller.session_read import read_frames
    delays = []
    with tempfile.TemporaryDirectory() as tmp:
        ring = FrameRing(64)
        log = SessionLog(Path(tmp) / "s.sqlite", ring, {"seed": 1}, flush_interval_s=0.05).start()
        try:
            for k in range(20):
                ring.times[ring.slot(), COL_FRAME] = k
                ring.commit()
                t = time.monotonic()
                while len(read_frames(log.path)["frame_id"]) <= k and time.monotonic() - t < 10:
                    time.sleep(0.002)
                delays.append(time.monotonic() - t)
        finally:
            log.close()
    return _result(max_visible_after_s=(max(delays), 0.3, "<="))


@check("simavr-clock")
def simavr_clock_check() -> dict:
    from benchmarks.timing_runs import simavr_ping_samples
    from firmware_bridge.clocksync import ClockSync
    samples = simavr_ping_samples(60)
    if samples is None:
        return {"skipped": "vpigeon-simavr is not built (make -C firmware_bridge/firmware simavr)"}
    sync = ClockSync(window=64, best_fraction=0.5, min_span_us=1_000_000)
    for s in samples:
        sync.add(s)
    late = samples[-10:]
    outside = sum(not (s.h0_ns - sync.uncertainty_ns <= sync.to_host_ns((s.t1_us + s.t2_us) // 2)
                       <= s.h3_ns + sync.uncertainty_ns) for s in late)
    return _result(min_rtt_ms=(sync.min_rtt_ns / 1e6, 5.0, "<="), uncertainty_ms=(sync.uncertainty_ns / 1e6, 5.0, "<="),
                   abs_drift_ppm=(abs(sync.drift_ppm), 2000.0, "<="), late_pongs_outside=(outside, 0, "<="))


@check("daemon-stall")
def daemon_stall_check() -> dict:
    from benchmarks.timing_runs import daemon_stall_run
    res = daemon_stall_run(stall_ms=400, watchdog_usec=200_000)
    if "skipped" in res:
        return res
    return _result(detect_ms=(res["detect_ms"], 20.0, "<="),
                   batch_minus_stall_slots=(abs(res["batch"] - res["stall_slots"]), 2, "<="),
                   watchdog_median_error_s=(abs(res["watchdog_median_s"] - 0.1), 0.03, "<="))


def run(names: list[str], load: int) -> dict:
    out: dict = {"load_burners": load, "checks": {}}
    cpu0, wall0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    with CpuBurners(load):
        for name in names:
            out["checks"][name] = globals()[CHECKS[name]]()
        out["loadavg_1min"] = os.getloadavg()[0]
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    out["wall_s"] = time.monotonic() - wall0
    out["cpu_s"] = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return out


def missed(res: dict) -> list[str]:
    return [f"{c}.{k}" for c, rows in res["checks"].items() for k, r in rows.items()
            if isinstance(r, dict) and not r["ok"]]


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog=argv[0] if argv else "timing", description=__doc__.split("\n")[0])
    p.add_argument("checks", nargs="*", help=f"some of {', '.join(CHECKS)} (default: all)")
    p.add_argument("--load", type=int, default=0, help="CPU burners beside the checks")
    p.add_argument("--json", action="store_true")
    p.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    args = p.parse_args(argv[1:])
    unknown = [c for c in args.checks if c not in CHECKS]
    if unknown:
        p.error(f"unknown check(s) {', '.join(unknown)}; choose from {', '.join(CHECKS)}")
    res = run(args.checks or list(CHECKS), args.load)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"load: {args.load} burners, 1-min load average {res['loadavg_1min']:.2f}; "
              f"wall {res['wall_s']:.1f} s, CPU {res['cpu_s']:.1f} s (this process)")
        for name, rows in res["checks"].items():
            if "skipped" in rows:
                print(f"{name:14s} skipped: {rows['skipped']}")
            for key, r in rows.items():
                if isinstance(r, dict):
                    print(f"{name:14s} {key:32s} {r['measured']:10.3f}  target {r['target']:>8s}  "
                          f"{'ok' if r['ok'] else 'MISSED'}")
    return 1 if args.strict and missed(res) else 0
