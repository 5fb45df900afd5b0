"""Figures of a benchmark run (rig loop or naive loop), ours/naive ratios, the table.

A *run* is the dict of :func:`benchmarks.rig_loop.collect` (per-slot arrays);
:func:`summarize` turns it into JSON-ready figures:

- ``stages``: per stage (model, post_process, render, present, sync_enqueue,
  log_enqueue), percentiles over the presented frames; ``render_and_present``
  is their sum for render + present (the rig's ``render`` only issues the GL
  commands and its ``present`` waits for them, ``glFinish``; the naive loop's
  ``render`` is draw + ``glFinish`` and its ``present`` the readback, so only
  the sum compares like with like);
- ``lateness``: wake - deadline over every slot; ``lateness_after_wait``
  over the slots the loop reached early (the previous record was committed
  before this slot's deadline): the clock's wake-up precision alone, without
  the overruns of earlier frames; ``overruns``: frames whose work took
  longer than a period;
- ``frame_work``: started -> record committed (presented frames);
- ``cpu_per_frame``: loop-thread CPU time per slot, and the process mean;
- ``dropped``: the loop's own count (skipped slots) and, comparable between
  loops, ``grid_slots_without_new_frame`` (120 Hz display slots from the
  first deadline to the last presentation in which no new frame was presented);
- ``memory``: peak RSS, RSS after warm-up and at the end, the growth and its
  slope after warm-up.
"""

from __future__ import annotations

import numpy as np

STAGES = ("model", "post_process", "render", "present", "sync_enqueue", "log_enqueue",
          "render_and_present")
STATS = ("median_us", "p99_us", "p99_9_us", "max_us")
#: targets of issue 9
LATENESS_P99_9_TARGET_US = 100.0
MEMORY_GROWTH_TOLERANCE_BYTES = 1 << 20


def percentiles_us(ns: np.ndarray) -> dict:
    """``{n, median_us, p99_us, p99_9_us, max_us}`` of ``ns`` (ns) in µs (``n = 0``: no values)."""
    if len(ns) == 0:
        return {"n": 0, **{s: None for s in STATS}}
    us = np.asarray(ns, np.float64) / 1e3
    p = np.percentile(us, [50, 99, 99.9])
    return {"n": int(us.size), "median_us": float(p[0]), "p99_us": float(p[1]),
            "p99_9_us": float(p[2]), "max_us": float(us.max())}


def grid_slots_without_new_frame(scheduled_ns: np.ndarray, presented_ns: np.ndarray,
                                 period_ns: int) -> int:
    """Display slots, from the first deadline to the last presentation, that got no new frame."""
    shown = presented_ns[presented_ns >= 0]
    if len(shown) == 0:
        return len(scheduled_ns)
    slot = (shown - scheduled_ns[0]) // period_ns
    n_slots = int(slot.max()) + 1
    return int(n_slots - len(np.unique(slot[slot >= 0])))


def memory_figures(rss_t_ns: np.ndarray, rss_bytes: np.ndarray, warmup_s: float, peak: int) -> dict:
    """Peak RSS, RSS after warm-up vs end, growth and slope (bytes/min) after warm-up."""
    after = rss_t_ns >= rss_t_ns[0] + warmup_s * 1e9
    t, r = rss_t_ns[after], rss_bytes[after]
    # ru_maxrss (the kernel's high-water mark) is synced lazily and can trail a /proc sample
    peak = max(int(peak), int(rss_bytes.max()))
    out = {"peak_rss_bytes": peak, "rss_start_bytes": int(rss_bytes[0]), "warmup_s": warmup_s,
           "samples_after_warmup": int(len(r))}
    if len(r) >= 2:
        slope = np.polyfit((t - t[0]) / 60e9, r.astype(np.float64), 1)[0]
        out.update(rss_after_warmup_bytes=int(r[0]), rss_end_bytes=int(r[-1]),
                   growth_after_warmup_bytes=int(r[-1] - r[0]), slope_bytes_per_min=float(slope))
    else:
        out.update(rss_after_warmup_bytes=None, rss_end_bytes=int(rss_bytes[-1]),
                   growth_after_warmup_bytes=None, slope_bytes_per_min=None)
    return out


def _lateness_after_wait(run: dict) -> np.ndarray:
    """Wake - deadline (ns) of the presented slots whose previous slot ended before their deadline."""
    started, scheduled = run["started_ns"], run["scheduled_ns"]
    prev_end = started[:-1] + run["work_ns"][:-1]
    ok = (prev_end < scheduled[1:]) & ~run["dropped"][1:] & ~run["dropped"][:-1]
    return (started[1:] - scheduled[1:])[ok]


def summarize(run: dict, period_ns: int) -> dict:
    """JSON-ready figures of one run (see the module docstring)."""
    shown = ~run["dropped"]
    n = len(run["scheduled_ns"])
    totals = run["totals"]
    stages = {**run["stages"], "render_and_present": run["stages"]["render"] + run["stages"]["present"]}
    return {
        "frames": int(n), "presented": int(shown.sum()),
        "stages": {s: percentiles_us(stages[s][shown]) for s in STAGES},
        "lateness": percentiles_us(run["started_ns"] - run["scheduled_ns"]),
        "lateness_after_wait": percentiles_us(_lateness_after_wait(run)),
        "overruns": int((run["work_ns"][shown] > period_ns).sum()),
        "frame_work": percentiles_us(run["work_ns"][shown]),
        "cpu_per_frame": {**percentiles_us(run["cpu_ns"]),
                          "process_mean_us": totals["process_cpu_s"] * 1e6 / max(n, 1)},
        "dropped": {"loop_skipped": int((~shown).sum()),
                    "grid_slots_without_new_frame": grid_slots_without_new_frame(
                        run["scheduled_ns"], run["presented_ns"], period_ns)},
        "memory": {**memory_figures(run["rss_t_ns"], run["rss_bytes"], run["warmup_s"],
                                    totals["peak_rss_bytes"]), "tracemalloc": totals.get("tracemalloc")},
        "totals": totals,
    }


def _ratio(a, b):
    if a is None or b is None or b == 0:
        return None
    return float(a) / float(b)


def ratios(ours: dict, naive: dict) -> dict:
    """ours / naive for every figure that both have (None where naive is 0 or missing)."""
    out = {"stages": {s: {k: _ratio(ours["stages"][s][k], naive["stages"][s][k]) for k in STATS}
                      for s in STAGES}}
    for fig in ("lateness", "lateness_after_wait", "frame_work", "cpu_per_frame"):
        out[fig] = {k: _ratio(ours[fig][k], naive[fig][k]) for k in STATS}
    out["cpu_per_frame"]["process_mean_us"] = _ratio(ours["cpu_per_frame"]["process_mean_us"],
                                                     naive["cpu_per_frame"]["process_mean_us"])
    d_o, d_n = ours["dropped"], naive["dropped"]
    out["dropped"] = {"grid_slots_without_new_frame": _ratio(d_o["grid_slots_without_new_frame"],
                                                             d_n["grid_slots_without_new_frame"])}
    out["memory"] = {k: _ratio(ours["memory"][k], naive["memory"][k])
                     for k in ("peak_rss_bytes", "growth_after_warmup_bytes")}
    return out


def targets(ours: dict) -> dict:
    """Issue 9's targets for one rig run: reached (bool) and the measured figure."""
    dropped = ours["dropped"]["loop_skipped"]
    late = ours["lateness"]["p99_9_us"]
    growth = ours["memory"]["growth_after_warmup_bytes"]
    return {"zero_dropped": {"reached": dropped == 0, "dropped": dropped},
            "lateness_p99_9_le_100us": {"reached": late is not None and late <= LATENESS_P99_9_TARGET_US,
                                        "p99_9_us": late},
            "no_memory_growth": {"reached": growth is not None and growth <= MEMORY_GROWTH_TOLERANCE_BYTES,
                                 "growth_after_warmup_bytes": growth,
                                 "tolerance_bytes": MEMORY_GROWTH_TOLERANCE_BYTES}}


def _fmt(v) -> str:
    return "-" if v is None else f"{v:9.1f}"


def _rows(name: str, a: dict, b: dict | None, r: dict | None) -> str:
    cells = " ".join(_fmt(a[k]) for k in STATS)
    if b is not None:
        cells += "  | " + " ".join(_fmt(b[k]) for k in STATS)
        cells += "  | " + " ".join("-" if r[k] is None else f"{r[k]:6.2f}" for k in ("median_us", "p99_9_us"))
    return f"{name:22s} {cells}"


def format_table(label: str, ours: dict, naive: dict | None = None, ratio: dict | None = None) -> str:
    """Readable table (µs): ours (median p99 p99.9 max) | naive | ratio (median, p99.9)."""
    head = f"{'':22s} {'median':>9s} {'p99':>9s} {'p99.9':>9s} {'max':>9s}"
    if naive is not None:
        head += "  | naive: median / p99 / p99.9 / max     | ours/naive med, p99.9"
    lines = [f"== {label} (µs) ==", head]
    for s in STAGES:
        lines.append(_rows(s, ours["stages"][s], naive and naive["stages"][s],
                           ratio and ratio["stages"][s]))
    for fig in ("frame_work", "lateness", "lateness_after_wait", "cpu_per_frame"):
        lines.append(_rows(fig, ours[fig], naive and naive[fig], ratio and ratio[fig]))
    d, m = ours["dropped"], ours["memory"]
    line = (f"frames {ours['frames']}, presented {ours['presented']}, dropped (loop) {d['loop_skipped']}, "
            f"display slots without a new frame {d['grid_slots_without_new_frame']}")
    if naive is not None:
        line += f" (naive: {naive['dropped']['grid_slots_without_new_frame']} of {naive['frames']} frames)"
    lines.append(line)
    lines.append(f"peak RSS {m['peak_rss_bytes'] / 2**20:.1f} MiB, growth after warm-up "
                 f"{_mib(m['growth_after_warmup_bytes'])}, process CPU per frame "
                 f"{ours['cpu_per_frame']['process_mean_us']:.0f} us")
    return "\n".join(lines)


def _mib(v) -> str:
    return "-" if v is None else f"{v / 2**20:+.2f} MiB"
