"""The plots of a session report, each a PNG (bytes) drawn with matplotlib's Agg backend.

Times on the x axes are seconds since the session's first slot (``t0_ns``).
"""

from __future__ import annotations

import io

import numpy as np

_MODE_COLOURS = {"generate": "#4c72b0", "playback": "#55a868", "hold": "#c4ad66", "blank": "#8c8c8c"}


def _figure(w_in: float = 8.0, h_in: float = 3.0):
    import matplotlib
    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    return Figure(figsize=(w_in, h_in), dpi=100, layout="constrained")


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _t_s(ns: np.ndarray, t0_ns: int) -> np.ndarray:
    return (np.asarray(ns, np.float64) - t0_ns) / 1e9


def plot_intervals(f: dict, t0_ns: int, period_ms: float) -> bytes:
    """Present-to-present interval of consecutive shown frames over time; drops marked."""
    fig = _figure()
    ax = fig.add_subplot()
    shown = (f["dropped"] == 0) & (f["presented_ns"] >= 0)
    p = f["presented_ns"][shown]
    if len(p) > 1:
        ax.plot(_t_s(p[1:], t0_ns), np.diff(p) / 1e6, ".", ms=2, color="#4c72b0", label="interval")
    ax.axhline(period_ms, color="k", lw=0.8, ls="--", label=f"period {period_ms:.2f} ms")
    drops = f["scheduled_ns"][f["dropped"] == 1]
    if len(drops):
        ax.plot(_t_s(drops, t0_ns), np.full(len(drops), period_ms), "|", color="#c44e52", ms=12,
                label=f"dropped slots ({len(drops)})")
    ax.set(xlabel="time (s)", ylabel="interval (ms)", title="frame intervals (presented)")
    ax.legend(loc="upper right", fontsize=8)
    return _png(fig)


def plot_lateness(late_ms: np.ndarray, period_ms: float, p99_limit_ms: float) -> bytes:
    """Histogram of presented - scheduled (ms), log counts; the period and the p99 limit marked."""
    fig = _figure()
    ax = fig.add_subplot()
    if len(late_ms):
        ax.hist(late_ms, bins=100, color="#4c72b0", log=True)
    ax.axvline(period_ms, color="#c44e52", lw=0.8, ls="--", label=f"one period ({period_ms:.2f} ms)")
    ax.axvline(p99_limit_ms, color="k", lw=0.8, ls=":", label=f"p99 limit ({p99_limit_ms:g} ms)")
    ax.set(xlabel="presented - scheduled (ms)", ylabel="frames", title="present lateness")
    ax.legend(loc="upper right", fontsize=8)
    return _png(fig)


def plot_sync(f: dict) -> bytes:
    """Histograms of pulse -> device edge (host clock) and present -> photodiode edge (ms)."""
    fig = _figure(8.0, 3.0)
    shown = f["dropped"] == 0
    for i, (title, a, b) in enumerate((("pulse -> device edge", "device_pulse_host_ns", "pulse_ns"),
                                       ("present -> photodiode", "photodiode_host_ns", "presented_ns"))):
        ax = fig.add_subplot(1, 2, i + 1)
        ok = shown & (f[a] >= 0) & (f[b] >= 0)
        values = (f[a][ok] - f[b][ok]) / 1e6
        if len(values):
            ax.hist(values, bins=60, color="#55a868")
            ax.set_title(f"{title} (median {np.median(values):.2f} ms, n={len(values)})", fontsize=9)
        else:
            ax.set_title(f"{title}: none joined", fontsize=9)
        ax.set(xlabel="ms", ylabel="frames")
    return _png(fig)


def plot_path(f: dict, arena: dict) -> bytes:
    """The virtual bird's body position on the arena floor (mm), coloured by time; the wall drawn."""
    from matplotlib.patches import Circle, Rectangle
    fig = _figure(5.0, 5.0)
    ax = fig.add_subplot()
    xy = f["world_pos_mm"][:, 0, :2]
    if len(xy):
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=np.arange(len(xy)), s=1, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="frame")
    cx, cy = (arena.get("center_mm") or [0.0, 0.0])[:2]
    if arena.get("shape") == "rectangle":
        w, h = arena.get("size_mm", [1200.0, 800.0])
        ax.add_patch(Rectangle((cx - w / 2, cy - h / 2), w, h, fill=False, color="k"))
    elif arena.get("radius_mm"):
        ax.add_patch(Circle((cx, cy), arena["radius_mm"], fill=False, color="k"))
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title="virtual bird's path (body)", aspect="equal")
    ax.autoscale_view()
    return _png(fig)


def plot_timeline(spans: list, period_ms: float, events: list[dict], f: dict) -> bytes:
    """Modes as coloured bands over time, events as labelled ticks, drop batches in red."""
    fig = _figure(8.0, 2.2)
    ax = fig.add_subplot()
    per_s = period_ms / 1000.0
    for mode, a, b in spans:
        ax.barh(0, (b - a) * per_s, left=a * per_s, height=0.6, color=_MODE_COLOURS.get(mode, "#999"),
                label=mode)
    seen = set()
    for e in events:
        if e["frame_id"] is None or e["kind"] in ("mode",):
            continue
        t = e["frame_id"] * per_s
        ax.axvline(t, color="k", lw=0.6)
        if e["kind"] not in seen:
            ax.text(t, 0.45, e["kind"], fontsize=7, rotation=30)
            seen.add(e["kind"])
    drops = np.flatnonzero(f["dropped"] == 1) * per_s
    if len(drops):
        ax.plot(drops, np.full(len(drops), -0.45), "|", color="#c44e52", ms=8)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    if unique:
        ax.legend(unique.values(), unique.keys(), loc="upper right", fontsize=7, ncol=len(unique))
    ax.set(xlabel="time (s)", yticks=[], ylim=(-0.7, 1.0), title="modes, events and drops")
    return _png(fig)
