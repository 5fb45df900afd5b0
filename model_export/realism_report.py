"""The realism section as a Markdown table and one PNG of overlaid histograms."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from model_export.realism import METRICS

#: issue 12's targets for a shipped bundle: key -> (comparison, bound)
TARGETS = {"turn_rate_ks": ("<=", 0.15), "speed_ks": ("<=", 0.15), "seed_corr_max": ("<=", 0.2),
           "hold_path_std_ratio": ("<=", 1.5), "circling": ("==", False)}


def _fmt(x, digits=3):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def meets(section: dict, key: str):
    """True/False if ``section[key]`` meets its target in :data:`TARGETS`, None if unknown."""
    value, (op, bound) = section.get(key), TARGETS[key]
    if value is None:
        return None
    return bool(value == bound) if op == "==" else bool(value <= bound)


def markdown_lines(section: dict) -> list[str]:
    """Markdown lines: one row per metric (medians, KS), then seeds, circling, hold std."""
    s = section["settings"]
    lines = [f"## Realism: {s['seeds']} seeds x {s['seconds']:g} s against the test data", "",
             "| metric | unit | data median | model median | KS distance | samples (data / model) |",
             "|---|---|---|---|---|---|"]
    for name, (label, unit) in METRICS.items():
        med, count = section[f"{name}_median"], section[f"{name}_count"]
        lines.append(f"| {label} | {unit} | {_fmt(med['data'], 2)} | {_fmt(med['model'], 2)} | "
                     f"{_fmt(section[f'{name}_ks'])} | {count['data']} / {count['model']} |")
    corr = section.get("seed_corr") or {}
    rates = ", ".join(f"{r:.1f}" for r in section["mean_turn_rate_deg_s"])
    hold = section["hold_path_std_mm"]
    lines += ["", f"- seed correlation after {s['settle_s']:g} s (largest |r| over seed pairs): "
              + ", ".join(f"{k} {_fmt(v)}" for k, v in corr.items())
              + f"; max {_fmt(section['seed_corr_max'])}",
              f"- mean turn rate per seed (deg/s): {rates}; circling (any |mean| > "
              f"{s['circling_deg_s']:g} deg/s): **{section['circling']}**",
              f"- hold-phase head path-length std: data {_fmt(hold['data'], 2)} mm, model "
              f"{_fmt(hold['model'], 2)} mm (ratio {_fmt(section['hold_path_std_ratio'], 2)})",
              "", "| target | value | bound | met |", "|---|---|---|---|"]
    for key, (op, bound) in TARGETS.items():
        lines.append(f"| {key} | {_fmt(section.get(key))} | {op} {bound} | {meets(section, key)} |")
    return lines + [""]


def plot_histograms(path: Path, samples: dict) -> None:
    """Overlaid data/model histograms of every realism metric, one panel each."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(METRICS)
    fig, axes = plt.subplots(2, (len(names) + 1) // 2, figsize=(16, 6.5), squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        d, m = samples["data"][name], samples["model"][name]
        both = np.concatenate([d, m])
        if both.size == 0:
            ax.set_visible(False)
            continue
        lo, hi = np.percentile(both, [0.5, 99.5])
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 40)
        for values, label, colour in ((d, "data", "0.3"), (m, "model", "tab:orange")):
            if values.size:
                ax.hist(np.clip(values, bins[0], bins[-1]), bins=bins, density=True,
                        histtype="step", lw=1.5, color=colour, label=label)
        label, unit = METRICS[name]
        ax.set_title(label, fontsize=9)
        ax.set_xlabel(unit, fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
