"""The closed-loop part of ``vpigeon bench --mode closedloop``: the tracker, the latency figures, the targets.

``closedloop`` runs the rig in closed-loop mode (behaviour ``orient`` towards a
``sim://circle`` live bird, or the same bird streamed through a local LSL
outlet with ``--tracker lsl``); ``open`` runs it in generate mode with the same
tracker process alive (the same machine load), in the same invocation. Per
presented closed-loop frame, from the session log:

- ``device_to_present``: the sample's capture (device) time -> present: the
  tracker's own latency (the sim's ``latency_ms``, or LSL's transport) plus ours;
- ``receive_to_present``: its arrival on this host -> present: the latency the
  rig adds (issue 17's target: p99 <= 12 ms at 120 Hz with 0 drops);
- ``read_to_present``: when the content process read it -> present (the content
  lead plus the render);
- ``sample_age_at_read``: arrival -> read (0 .. one tracker period).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

import numpy as np

from benchmarks.report import percentiles_us

TRACKER_KINDS = ("sim", "lsl")
#: issue 17's target: sample arrival -> present p99 at 120 Hz
RECEIVE_TO_PRESENT_P99_TARGET_US = 12_000.0


def sim_url(rate_hz: float) -> str:
    """The benchmark's live bird: a circle around the virtual bird's start, 2 ms (+ 0.5 ms) tracker latency."""
    return f"sim://circle?radius_mm=300&period_s=8&rate_hz={rate_hz:g}&latency_ms=2&jitter_ms=0.5&seed=1"


@contextlib.contextmanager
def tracker_url(kind: str, rate_hz: float):
    """The tracking URL of ``kind``; for ``lsl`` a local outlet streams the sim bird meanwhile."""
    if kind == "sim":
        yield sim_url(rate_hz)
        return
    name = f"vpigeon-bench-{os.getpid()}"
    proc = subprocess.Popen([sys.executable, "-m", "controller.tracking.lsl_serve", name, sim_url(rate_hz)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        if proc.stdout.readline().strip() != "ready":
            raise RuntimeError("the LSL test outlet did not start")
        yield f"lsl://{name}?type=MoCap"
    finally:
        proc.kill()
        proc.wait(10)


def track_arrays(log_path, frames: dict) -> dict:
    """Per-frame tracking columns aligned to ``frames`` (-1 where a frame has no record)."""
    from controller.cli_session import track_by_frame
    from controller.session_read import read_tracking
    aligned = track_by_frame(frames, read_tracking(log_path))
    return {k[len("track_"):]: v for k, v in aligned.items()
            if k in ("track_track_state", "track_sample_device_ns", "track_sample_receive_ns",
                     "track_sample_read_ns")}


def closed_loop_figures(run: dict) -> dict:
    """Latency figures (µs) of the presented closed-loop frames of a run (``{"frames": 0}`` without any)."""
    from controller.records import TrackState
    t = run.get("track")
    if t is None or not np.any(t["track_state"] > 0):
        return {"frames": 0}
    used = (t["track_state"] == TrackState.TRACKING) & ~run["dropped"]
    p = run["presented_ns"][used]
    codes, counts = np.unique(t["track_state"][t["track_state"] > 0], return_counts=True)
    return {"frames": int((t["track_state"] > 0).sum()),
            "states": {TrackState(int(c)).name.lower(): int(n) for c, n in zip(codes, counts)},
            "device_to_present": percentiles_us(p - t["sample_device_ns"][used]),
            "receive_to_present": percentiles_us(p - t["sample_receive_ns"][used]),
            "read_to_present": percentiles_us(p - t["sample_read_ns"][used]),
            "sample_age_at_read": percentiles_us((t["sample_read_ns"] - t["sample_receive_ns"])[used]),
            "tracker": run["totals"].get("tracker", {})}


def closed_loop_targets(summary: dict) -> dict:
    """Issue 17's target for one closed-loop run: reached (bool) and the measured figures."""
    c = summary.get("closed_loop", {})
    p99 = c.get("receive_to_present", {}).get("p99_us") if c.get("frames") else None
    dropped = summary["dropped"]["loop_skipped"]
    return {"receive_to_present_p99_le_12ms_zero_dropped": {
        "reached": p99 is not None and p99 <= RECEIVE_TO_PRESENT_P99_TARGET_US and dropped == 0,
        "receive_to_present_p99_us": p99, "dropped": dropped}}


def format_lines(summary: dict) -> list[str]:
    """Readable lines of the closed-loop figures."""
    c = summary.get("closed_loop", {})
    if not c.get("frames"):
        return []
    lines = [f"closed loop: {c['frames']} frames, states {c['states']}"]
    for key in ("device_to_present", "receive_to_present", "read_to_present", "sample_age_at_read"):
        s = c[key]
        if s["n"]:
            lines.append(f"  {key:20s} median {s['median_us'] / 1e3:7.2f}  p99 {s['p99_us'] / 1e3:7.2f}  "
                         f"p99.9 {s['p99_9_us'] / 1e3:7.2f}  max {s['max_us'] / 1e3:7.2f} ms  (n={s['n']})")
    tr = c.get("tracker", {})
    if tr:
        lines.append(f"  tracker: received {tr.get('received')}, accepted {tr.get('accepted')}, rejected "
                     + ", ".join(f"{k[9:]} {v}" for k, v in tr.items() if k.startswith("rejected_")))
    return lines
