"""PNG figure of a benchmark: present lateness and loop CPU per slot, every variant overlaid.

Top row: histograms (log counts) of present lateness (presented - scheduled)
and of the loop thread's CPU time per slot; bottom row: their time series, with
dropped slots marked at the bottom. The frame period is marked as a line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_runs(runs: dict[str, dict], period_ns: int, title: str, out_png: Path) -> Path:
    """Write ``out_png`` for ``runs`` (variant name -> run dict of :func:`benchmarks.rig_loop.collect`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(13, 8))
    period_ms = period_ns / 1e6
    for name, run in runs.items():
        shown = ~run["dropped"]
        late_ms = (run["presented_ns"] - run["scheduled_ns"])[shown] / 1e6
        cpu_ms = run["cpu_ns"] / 1e6
        t_s = (run["scheduled_ns"] - run["scheduled_ns"][0]) / 1e9
        axes[0, 0].hist(_clip_log(late_ms), bins=np.logspace(-3, 4, 141), histtype="step", log=True,
                        label=f"{name} ({int((~shown).sum())} dropped)")
        axes[0, 1].hist(cpu_ms, bins=200, histtype="step", log=True, label=name)
        line, = axes[1, 0].plot(t_s[shown], _clip_log(late_ms), ".", ms=1, label=name)
        axes[1, 0].plot(t_s[~shown], np.full((~shown).sum(), 1e-3), "|", ms=8, color=line.get_color())
        axes[1, 1].plot(t_s[:len(cpu_ms)], cpu_ms, ".", ms=1, label=name)
    _mark(axes[0, 0], period_ms, "late: one period", vertical=True)
    _mark(axes[1, 0], period_ms, "late: one period", vertical=False)
    _mark(axes[0, 1], period_ms, "frame period", vertical=True)
    _mark(axes[1, 1], period_ms, "frame period", vertical=False)
    axes[0, 0].set(xlabel="present lateness: presented - deadline (ms, clipped at 1e-3)", ylabel="frames",
                   xscale="log")
    axes[0, 1].set(xlabel="loop-thread CPU per slot (ms)", ylabel="slots")
    axes[1, 0].set(xlabel="time in run (s); | = dropped slot", ylabel="present lateness (ms)", yscale="log")
    axes[1, 1].set(xlabel="time in run (s)", ylabel="loop CPU per slot (ms)")
    for ax in axes.ravel():
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png


def _clip_log(ms: np.ndarray) -> np.ndarray:
    return np.maximum(ms, 1e-3)


def _mark(ax, value_ms: float, label: str, vertical: bool) -> None:
    line = ax.axvline if vertical else ax.axhline
    line(value_ms, color="red", ls="--", lw=1, label=f"{label} {value_ms:.2f} ms")
