"""The numbers of a session report: timing, drops and their likely causes, sync, the verdict.

:func:`session_figures` works on what :mod:`controller.session_read` returns
(frames as arrays, meta, events) and never on the file itself, so it runs
the same on a finished and on a cut-off session.
"""

from __future__ import annotations

import numpy as np

from controller.config import ReportConfig
from controller.records import MODE_NAMES
from controller.session_stats import (CLEAN_ENDS, late_threshold_ns, lateness_ns, modes_played,
                                      session_end, verdict_checks)

#: a device disconnect this long before a drop batch is named as its cause (ns)
_DISCONNECT_WINDOW_NS = 1_000_000_000


def _stats_ms(values_ns: np.ndarray) -> dict:
    """n, p50, p95, p99, max in ms (``{"n": 0}`` when empty)."""
    if len(values_ns) == 0:
        return {"n": 0}
    ms = np.asarray(values_ns, np.float64) / 1e6
    p = np.percentile(ms, [50, 95, 99])
    return {"n": int(len(ms)), "p50_ms": float(p[0]), "p95_ms": float(p[1]), "p99_ms": float(p[2]),
            "max_ms": float(ms.max())}


def drop_batches(dropped: np.ndarray, started_ns: np.ndarray) -> list[tuple[int, int]]:
    """``(first_frame, length)`` of each drop batch (consecutive drops decided at one instant)."""
    out: list[tuple[int, int]] = []
    for j in np.flatnonzero(dropped):
        j = int(j)
        if out and out[-1][0] + out[-1][1] == j and started_ns[j] == started_ns[out[-1][0]]:
            out[-1] = (out[-1][0], out[-1][1] + 1)
        else:
            out.append((j, 1))
    return out


def drop_cause(f: dict, events: list[dict], first: int, period_ns: int) -> str:
    """The likeliest cause of the drop batch starting at ``first``, in words."""
    prev = first - 1
    for e in events:
        if e["kind"] == "stall" and e["frame_id"] is not None and prev - 1 <= e["frame_id"] <= prev:
            return f"injected stall ({e['detail'].get('ms')} ms)"
    detected = int(f["started_ns"][first])
    for e in events:
        if e["kind"] == "device_disconnect" and e["host_ns"] is not None and \
                0 <= detected - e["host_ns"] <= _DISCONNECT_WINDOW_NS:
            return "sync device disconnected"
        if e["kind"] == "mode" and e["frame_id"] and prev <= e["frame_id"] <= first:
            return f"mode switch to {e['detail'].get('mode')} (frame {e['frame_id']})"
    if prev < 0:
        return "session start: slot 0 was missed"
    stages = {"model": f["pose_ready_ns"][prev] - f["started_ns"][prev],
              "render": f["render_done_ns"][prev] - f["pose_ready_ns"][prev],
              "present": f["presented_ns"][prev] - f["render_done_ns"][prev],
              "pulse": f["pulse_ns"][prev] - f["presented_ns"][prev]}
    if f["dropped"][prev] == 0:
        name, took = max(stages.items(), key=lambda kv: kv[1])
        if took > period_ns // 2:
            return f"slow {name} in frame {prev} ({took / 1e6:.1f} ms)"
        gap = detected - int(f["pulse_ns"][prev])
        if gap > period_ns:
            return f"loop not scheduled for {gap / 1e6:.1f} ms after frame {prev} (CPU contention)"
    return "late start of the slot (scheduling)"


def _sync(f: dict, shown: np.ndarray) -> dict:
    acked = f["device_pulse_us"][shown] >= 0
    mapped = f["device_pulse_host_ns"][shown] >= 0
    seen = f["photodiode_host_ns"][shown] >= 0
    n = int(shown.sum())
    pulse_edge = (f["device_pulse_host_ns"] - f["pulse_ns"])[shown][mapped]
    photo = (f["photodiode_host_ns"] - f["presented_ns"])[shown][seen]
    return {"acked": int(acked.sum()), "missing_ack_fraction": (1 - acked.mean()) if n else None,
            "photodiode_seen": int(seen.sum()),
            "missing_photodiode_fraction": (1 - seen.mean()) if n else None,
            "pulse_to_edge": _stats_ms(pulse_edge), "present_to_photodiode": _stats_ms(photo)}


def mode_spans(f: dict) -> list[tuple[str, int, int]]:
    """``(mode name, first frame, end frame)`` of each run of one mode (from the frames' mode column)."""
    mode = f["mode"]
    if len(mode) == 0:
        return []
    cuts = np.flatnonzero(np.diff(mode)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(mode)]])
    return [(MODE_NAMES.get(int(mode[s]), "?"), int(s), int(e)) for s, e in zip(starts, ends)]


def thresholds(meta: dict, override: ReportConfig | None = None) -> dict:
    """The ``[report]`` thresholds: ``override`` (``--config``), else the session's config, else defaults."""
    if override is not None:
        return dict(vars(override))
    return {**vars(ReportConfig()), **(meta.get("config", {}).get("report") or {})}


def session_figures(f: dict, meta: dict, events: list[dict], limits: dict) -> dict:
    """Every figure of the report and its verdict (see the module docstring of session_report)."""
    period_ns = int(meta.get("period_ns") or 0)
    n = len(f["frame_id"])
    shown = (f["dropped"] == 0) & (f["presented_ns"] >= 0)
    late_ns = lateness_ns(f)
    n_shown = int(shown.sum())
    late = int((late_ns > late_threshold_ns(period_ns)).sum())
    batches = drop_batches(f["dropped"] == 1, f["started_ns"])
    lat = _stats_ms(late_ns)
    sync = _sync(f, shown)
    figures = {
        "frames": n, "shown": n_shown, "dropped": int(n - n_shown), "period_ms": period_ns / 1e6,
        "duration_s": n * period_ns / 1e9, "drop_fraction": (n - n_shown) / n if n else None,
        "late": late, "late_fraction": late / n_shown if n_shown else None,
        "lateness": lat, "p99_lateness_ms": lat.get("p99_ms"),
        "present_interval": _stats_ms(np.diff(f["presented_ns"][shown])),
        "drops": [{"frame": a, "length": k, "cause": drop_cause(f, events, a, period_ns)}
                  for a, k in batches],
        "sync": sync, "missing_ack_fraction": sync["missing_ack_fraction"],
        "missing_photodiode_fraction": sync["missing_photodiode_fraction"],
        "modes": modes_played(events), "mode_spans": mode_spans(f), "end": session_end(events, meta),
    }
    checks = verdict_checks(figures, limits)
    figures["checks"] = [{"name": c.name, "value": c.value, "limit": c.limit, "unit": c.unit, "ok": c.ok}
                         for c in checks]
    figures["usable"] = bool(n_shown) and all(c.ok for c in checks)
    figures["cut_off"] = figures["end"] not in CLEAN_ENDS
    return figures


def verdict_line(figures: dict) -> str:
    """``usable`` / ``NOT usable`` with the failed checks, and how the session ended."""
    failed = [c for c in figures["checks"] if not c["ok"]]
    why = "; ".join(f"{c['name']} {c['value']:.4g}{c['unit']} > {c['limit']:g}{c['unit']}" for c in failed)
    if not figures["shown"]:
        why = "no frame was shown"
    text = "usable" if figures["usable"] else f"NOT usable: {why}"
    end = figures["end"]
    if end == "cut off":
        text += " (the session was cut off: no clean end was logged; the last flush interval may be missing)"
    elif end not in CLEAN_ENDS:
        text += f" (the session ended by {end})"
    return text
