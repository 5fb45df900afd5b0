"""Figures of a benchmark run, ours/baseline ratios, the targets and the readable table.

A *run* is the dict of :func:`benchmarks.rig_loop.collect` (per-slot arrays)
or :func:`benchmarks.naive_loop.run_naive`; :func:`summarize` turns it into
JSON-ready figures:

- ``present_lateness``: ``presented - scheduled`` over the presented frames
  (what the bird meets); ``late``: frames presented more than one period
  after their deadline; ``wake_lateness``: the loop's wake-up - deadline (a
  diagnostic of the clock, not the figure that counts);
- ``pulse_to_edge``: the device's pulse edge (ACK time mapped to the host
  clock) - the moment ``send_pulse`` returned; ``present_to_edge``: edge -
  present;
- ``stages``: per stage of the variant (serial: model, post-process, render,
  present inside the slot; pipelined: content lead and render lead before the
  deadline, render, present; both: pulse, log enqueue), over presented frames;
- ``cpu_per_frame``: loop-thread CPU per slot; process means (this process
  and the content process);
- ``dropped``: the loop's skipped slots, by reason, and
  ``grid_slots_without_new_frame`` (120 Hz slots from the first deadline to
  the last presentation in which no new frame was presented; comparable with
  the naive loop);
- ``memory``: peak RSS, RSS after warm-up and at the end (this process plus
  the content process), the growth and its slope after warm-up.
"""

from __future__ import annotations

import numpy as np

STATS = ("median_us", "p99_us", "p99_9_us", "max_us")
#: targets of issue 13 (present lateness, pulse -> edge, memory), on this 2-core VM
PRESENT_P99_TARGET_US = 1000.0
PRESENT_P99_9_TARGET_US = 2000.0
PULSE_EDGE_P99_TARGET_US = 1000.0
MEMORY_GROWTH_TOLERANCE_BYTES = 1 << 20
_RATIO_FIGURES = ("present_lateness", "wake_lateness", "pulse_to_edge", "present_to_edge", "cpu_per_frame")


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


#: RSS is compared as the median over this long a window (s) at each end: malloc's arenas make
#: single samples swing by ~1.5 MiB either way over seconds (measured over 10-minute runs)
MEMORY_WINDOW_S = 60.0


def memory_figures(rss_t_ns: np.ndarray, rss_bytes: np.ndarray, warmup_s: float, peak: int) -> dict:
    """Peak RSS, RSS after warm-up vs end, growth and slope (bytes/min) after warm-up.

    ``growth_after_warmup_bytes`` is the median RSS of the last :data:`MEMORY_WINDOW_S`
    minus that of the first window after the warm-up when the run holds two such
    windows, else the last sample minus the first after the warm-up.
    """
    after = rss_t_ns >= rss_t_ns[0] + warmup_s * 1e9
    t, r = rss_t_ns[after], rss_bytes[after]
    # ru_maxrss (the kernel's high-water mark) is synced lazily and can trail a /proc sample
    peak = max(int(peak), int(rss_bytes.max()))
    out = {"peak_rss_bytes": peak, "rss_start_bytes": int(rss_bytes[0]), "warmup_s": warmup_s,
           "samples_after_warmup": int(len(r))}
    if len(r) >= 2:
        slope = np.polyfit((t - t[0]) / 60e9, r.astype(np.float64), 1)[0]
        window = MEMORY_WINDOW_S * 1e9
        if t[-1] - t[0] >= 2 * window:
            first, last = np.median(r[t <= t[0] + window]), np.median(r[t >= t[-1] - window])
        else:
            first, last = r[0], r[-1]
        out.update(rss_after_warmup_bytes=int(first), rss_end_bytes=int(last),
                   growth_after_warmup_bytes=int(last - first), slope_bytes_per_min=float(slope),
                   growth_measured_as="medians of the first and last minute" if t[-1] - t[0] >= 2 * window
                   else "last sample - first sample")
    else:
        out.update(rss_after_warmup_bytes=None, rss_end_bytes=int(rss_bytes[-1]),
                   growth_after_warmup_bytes=None, slope_bytes_per_min=None)
    return out


def _drop_reasons(run: dict) -> dict:
    from controller.records import DropReason
    reasons = run.get("drop_reason")
    if reasons is None:
        return {}
    codes, counts = np.unique(reasons[run["dropped"]], return_counts=True)
    return {DropReason(int(c)).name.lower(): int(n) for c, n in zip(codes, counts)}


def present_sources(run: dict) -> dict:
    """Shown frames by the clock of their ``presented_ns``, and the fraction with driver flip times."""
    from controller.records import PresentSource
    source, shown = run.get("present_source"), ~run["dropped"]
    if source is None or not shown.any():
        return {"driver": 0, "host": 0, "driver_fraction": None}
    driver = int((source[shown] == PresentSource.DRIVER).sum())
    return {"driver": driver, "host": int((source[shown] == PresentSource.HOST).sum()),
            "driver_fraction": driver / int(shown.sum())}


def _edges(run: dict, shown: np.ndarray) -> tuple[dict, dict]:
    edge = run.get("edge_ns")
    if edge is None:
        return percentiles_us(np.zeros(0)), percentiles_us(np.zeros(0))
    ok = shown & (edge >= 0)
    return (percentiles_us((edge - run["pulse_ns"])[ok]),
            percentiles_us((edge - run["presented_ns"])[ok]))


def summarize(run: dict, period_ns: int) -> dict:
    """JSON-ready figures of one run (see the module docstring)."""
    shown = ~run["dropped"]
    n = len(run["scheduled_ns"])
    totals = run["totals"]
    lateness = (run["presented_ns"] - run["scheduled_ns"])[shown]
    pulse_to_edge, present_to_edge = _edges(run, shown)
    cpu_s = totals["process_cpu_s"] + totals.get("content_process_cpu_s", 0.0)
    return {
        "frames": int(n), "presented": int(shown.sum()), "late": int((lateness > period_ns).sum()),
        "present_lateness": percentiles_us(lateness),
        "wake_lateness": percentiles_us((run["started_ns"] - run["scheduled_ns"])[shown]),
        "pulse_to_edge": pulse_to_edge, "present_to_edge": present_to_edge,
        "stages": {s: percentiles_us(v[shown]) for s, v in run["stages"].items()},
        "cpu_per_frame": {**percentiles_us(run["cpu_ns"]),
                          "process_mean_us": totals["process_cpu_s"] * 1e6 / max(n, 1),
                          "processes_mean_us": cpu_s * 1e6 / max(n, 1)},
        "dropped": {"loop_skipped": int((~shown).sum()), "by_reason": _drop_reasons(run),
                    "grid_slots_without_new_frame": grid_slots_without_new_frame(
                        run["scheduled_ns"], run["presented_ns"], period_ns)},
        "present_source": present_sources(run),
        "memory": {**memory_figures(run["rss_t_ns"], run["rss_bytes"], run["warmup_s"],
                                    totals["peak_rss_bytes"]), "tracemalloc": totals.get("tracemalloc")},
        "totals": totals,
    }


#: ratio name -> (variant, its baseline); ``NAME_vs_naive`` pairs a variant with ``naive``
RATIO_PAIRS = {"ours": ("ours", "serial"), "closedloop": ("closedloop", "open")}


def ratio_pair(name: str) -> tuple[str, str]:
    """(variant, baseline) of the ratio called ``name`` in a result's ``ratios``."""
    return RATIO_PAIRS.get(name, (name.removesuffix("_vs_naive"), "naive"))


def drop_fraction(v: dict) -> float:
    """Dropped slots / slots of one run's summary."""
    return v["dropped"]["loop_skipped"] / max(v["frames"], 1)


def drop_ratio(variants: dict, name: str) -> float | None:
    """Drop fraction of ratio ``name``'s variant / its baseline's (the runs may differ in length);
    None when either is missing or the baseline dropped nothing."""
    mine, base = ratio_pair(name)
    if mine not in variants or base not in variants:
        return None
    return _ratio(drop_fraction(variants[mine]), drop_fraction(variants[base]))


def _ratio(a, b):
    if a is None or b is None or b == 0:
        return None
    return float(a) / float(b)


def ratios(ours: dict, base: dict) -> dict:
    """ours / base for every figure that both have (None where base is 0 or missing)."""
    common = sorted(set(ours["stages"]) & set(base["stages"]))
    out = {"stages": {s: {k: _ratio(ours["stages"][s][k], base["stages"][s][k]) for k in STATS}
                      for s in common}}
    for fig in _RATIO_FIGURES:
        out[fig] = {k: _ratio(ours[fig][k], base[fig][k]) for k in STATS}
    for key in ("process_mean_us", "processes_mean_us"):
        out["cpu_per_frame"][key] = _ratio(ours["cpu_per_frame"][key], base["cpu_per_frame"][key])
    # the runs may differ in length (--serial-seconds): compare drop rates, not counts
    out["dropped"] = {"fraction": _ratio(drop_fraction(ours), drop_fraction(base))}
    out["memory"] = {k: _ratio(ours["memory"][k], base["memory"][k])
                     for k in ("peak_rss_bytes", "growth_after_warmup_bytes")}
    return out


def targets(v: dict) -> dict:
    """Issue 13's targets for one rig run: reached (bool) and the measured figure."""
    dropped = v["dropped"]["loop_skipped"]
    lat, edge = v["present_lateness"], v["pulse_to_edge"]
    growth = v["memory"]["growth_after_warmup_bytes"]

    def le(value, limit):
        return value is not None and value <= limit

    return {"zero_dropped": {"reached": dropped == 0, "dropped": dropped},
            "present_lateness_p99_le_1ms": {"reached": le(lat["p99_us"], PRESENT_P99_TARGET_US),
                                            "p99_us": lat["p99_us"]},
            "present_lateness_p99_9_le_2ms": {"reached": le(lat["p99_9_us"], PRESENT_P99_9_TARGET_US),
                                              "p99_9_us": lat["p99_9_us"]},
            "pulse_to_edge_p99_le_1ms": {"reached": le(edge["p99_us"], PULSE_EDGE_P99_TARGET_US),
                                         "p99_us": edge["p99_us"]},
            "memory_growth_le_1MiB": {"reached": le(growth, MEMORY_GROWTH_TOLERANCE_BYTES),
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


def format_table(label: str, ours: dict, base: dict | None = None, ratio: dict | None = None,
                 base_name: str = "serial") -> str:
    """Readable table (µs): ours (median p99 p99.9 max) | base | ratio (median, p99.9)."""
    head = f"{'':22s} {'median':>9s} {'p99':>9s} {'p99.9':>9s} {'max':>9s}"
    if base is not None:
        head += f"  | {base_name}: median / p99 / p99.9 / max  | ours/{base_name} med, p99.9"
    lines = [f"== {label} (µs) ==", head]
    for fig in _RATIO_FIGURES:
        lines.append(_rows(fig, ours[fig], base and base[fig], ratio and ratio[fig]))
    for s in ours["stages"]:
        in_base = base is not None and s in base["stages"]
        lines.append(_rows(f"stage {s}", ours["stages"][s], base["stages"][s] if in_base else None,
                           ratio["stages"][s] if in_base and ratio else None))
    d, m = ours["dropped"], ours["memory"]
    reasons = ", ".join(f"{k} {n}" for k, n in d["by_reason"].items()) or "none"
    line = (f"frames {ours['frames']}, presented {ours['presented']}, dropped {d['loop_skipped']} "
            f"({reasons}), late {ours['late']}, display slots without a new frame "
            f"{d['grid_slots_without_new_frame']}")
    if base is not None:
        line += f" ({base_name}: dropped {base['dropped']['loop_skipped']} of {base['frames']})"
    lines.append(line)
    src = ours.get("present_source") or {}
    if src.get("driver_fraction") is not None:
        lines.append(f"presented_ns from driver flip times: {src['driver']} of {src['driver'] + src['host']}"
                     f" ({100 * src['driver_fraction']:.1f} %); host time after swap: {src['host']}")
    lines.append(f"peak RSS {m['peak_rss_bytes'] / 2**20:.1f} MiB, growth after warm-up "
                 f"{_mib(m['growth_after_warmup_bytes'])}, CPU per frame {ours['cpu_per_frame']['process_mean_us']:.0f}"
                 f" us (+ content process: {ours['cpu_per_frame']['processes_mean_us']:.0f} us)")
    return "\n".join(lines)


def _mib(v) -> str:
    return "-" if v is None else f"{v / 2**20:+.2f} MiB"
