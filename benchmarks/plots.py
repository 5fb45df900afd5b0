"""PNG figures of a benchmark: histograms and time series of frame work and lateness.

One figure per variant (``ours``, ``naive``, ``ours_fifo`` ...): top row the
histograms (log counts) of frame work and of lateness, bottom row their time
series; the frame period and the drop threshold are marked as lines.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_runs(runs: dict[str, dict], period_ns: int, threshold_ns: int, title: str, out_png: Path) -> Path:
    """Write ``out_png`` for ``runs`` (variant name -> run dict of :func:`benchmarks.rig_loop.collect`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(13, 8))
    period_ms, thr_ms = period_ns / 1e6, (period_ns + threshold_ns) / 1e6
    for name, run in runs.items():
        shown = ~run["dropped"]
        work_ms = run["work_ns"][shown] / 1e6
        late_ms = (run["started_ns"] - run["scheduled_ns"]) / 1e6
        t_s = (run["started_ns"] - run["scheduled_ns"][0]) / 1e9  # wall time (the naive loop drifts)
        axes[0, 0].hist(work_ms, bins=200, histtype="step", log=True, label=name)
        axes[0, 1].hist(_clip_log(late_ms), bins=np.logspace(-4, 4, 161), histtype="step", log=True, label=name)
        axes[1, 0].plot(t_s[shown], work_ms, ".", ms=1, label=name)
        axes[1, 1].plot(t_s, np.maximum(late_ms, 1e-4), ".", ms=1, label=name)
    for ax in (axes[0, 0], axes[1, 0]):
        _mark(ax, period_ms, "frame period", vertical=ax is axes[0, 0])
    _mark(axes[0, 1], thr_ms - period_ms, "drop threshold", vertical=True)
    _mark(axes[1, 1], thr_ms - period_ms, "drop threshold", vertical=False)
    axes[0, 0].set(xlabel="frame work: wake -> record committed (ms)", ylabel="frames")
    axes[0, 1].set(xlabel="lateness: wake - deadline (ms, clipped at 1e-4)", ylabel="slots", xscale="log")
    axes[1, 0].set(xlabel="time in run (s)", ylabel="frame work (ms)")
    axes[1, 1].set(xlabel="time in run (s)", ylabel="lateness (ms)", yscale="log")
    for ax in axes.ravel():
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png


def _clip_log(ms: np.ndarray) -> np.ndarray:
    return np.maximum(ms, 1e-4)


def _mark(ax, value_ms: float, label: str, vertical: bool) -> None:
    line = ax.axvline if vertical else ax.axhline
    line(value_ms, color="red", ls="--", lw=1, label=f"{label} {value_ms:.2f} ms")
