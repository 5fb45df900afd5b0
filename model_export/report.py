"""Write an evaluation's report.json, report.md and PNG figures (schema: docs/report-schema.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from model_export.evaluate import MODEL_LABELS
from model_export.headbob import HOLD, stretches
from model_export.realism_report import markdown_lines as realism_lines
from model_export.realism_report import plot_histograms

#: the paper's figures (Zeiler et al. 2009, Tables 1 and 2)
PAPER_TABLE1 = {"data": {"hold": {"path_length": 0.58, "yaw": 0.96},
                         "thrust": {"path_length": 30.87, "yaw": 23.09}},
                "crbm2": {"hold": {"path_length": 3.58, "yaw": 2.71},
                          "thrust": {"path_length": 31.18, "yaw": 19.69}},
                "ar": {"hold": {"path_length": 11.54, "yaw": 6.68},
                       "thrust": {"path_length": 21.18, "yaw": 13.65}}}
PAPER_TABLE2 = {"nn": 63.73, "ar": 2.68, "rbm1": 26.43, "rbm2": 31.31, "crbm1_fe": 5.61,
                "crbm2_gibbs": 8.27}


def _clean(value):
    """JSON-safe copy: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def ratios(head_bob: dict) -> dict:
    """``ratio[model][signal]`` = thrust std / hold std."""
    out = {}
    for name, table in head_bob.items():
        out[name] = {s: (table["thrust"][s] / table["hold"][s]
                         if table["hold"][s] and table["hold"][s] > 0 else None)
                     for s in table["hold"]}
    return out


def _fmt(x, digits=2):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def markdown(report: dict) -> str:
    """The report as Markdown tables beside the paper's figures."""
    source = (f"bundle: `{report['bundle']}`" if "bundle" in report
              else f"model: `{report['model']}`")
    lines = ["# vpigeon evaluation report", "", f"{source}  ", f"test data: `{report['data']}`", ""]
    if "realism" in report:
        lines += realism_lines(report["realism"])
    if "head_bob" in report:
        lines += _table1_lines(report)
    lines += _fill_lines(report["fill_in"])
    figures = ["`realism_hist.png`"] + (["`fig3_headbob.png`", "`fig5_nstep.png`"]
                                        if "head_bob" in report else [])
    lines += ["", f"Figures: {', '.join(figures)}; data: `report.json`.", ""]
    return "\n".join(lines)


def _table1_lines(report: dict) -> list:
    lines = ["## Table 1: mean std within phases (path length mm / yaw deg)", "",
             "| motion | phase | path length (mm) | yaw (deg) | paper path | paper yaw | stretches |",
             "|---|---|---|---|---|---|---|"]
    for name, table in report["head_bob"].items():
        paper = PAPER_TABLE1.get(name, {})
        for phase in ("hold", "thrust"):
            row, pp = table[phase], paper.get(phase, {})
            count = report["head_bob_counts"][name][phase]
            lines.append(f"| {name} | {phase} | {_fmt(row['path_length'])} | {_fmt(row['yaw'])} | "
                         f"{_fmt(pp.get('path_length'))} | {_fmt(pp.get('yaw'))} | "
                         f"{count['path_length']} / {count['yaw']} |")
    lines += ["", "thrust/hold ratio: " + ", ".join(
        f"{m}: {_fmt(r['path_length'], 1)} (path) / {_fmt(r['yaw'], 1)} (yaw)"
        for m, r in report["head_bob_ratio"].items())]
    det = report.get("head_bob_detection")
    if det:
        lines += ["", "Hold detection vs ground truth (frame-wise): " + ", ".join(
            f"{s}: precision {_fmt(d['precision'], 3)}, recall {_fmt(d['recall'], 3)}"
            for s, d in det.items())]
    return lines + [""]


def _fill_lines(fill: dict) -> list:
    lines = [f"## Table 2: 1-step right-foot error (mm), {fill['one_step_frames']} frames", "",
             "| model | mean | std (trials) | paper |", "|---|---|---|---|"]
    for name, r in fill["one_step_mm"].items():
        lines.append(f"| {MODEL_LABELS.get(name, name)} | {_fmt(r['mean'])} | "
                     f"{_fmt(r['std'])} ({r['trials']}) | {_fmt(PAPER_TABLE2.get(name))} |")
    lines += ["", "Below the copy-last-frame baseline: "
              + (", ".join(MODEL_LABELS.get(n, n) for n in fill["beats_last"]) or "none")]
    if "n_step_mm" not in fill:
        return lines
    lines += ["", f"## Fig. 5: N-step error (mm), {fill['n_step_starts']} starts", "",
              "| model | " + " | ".join(f"n={n}" for n in _ticks(fill)) + " |",
              "|---|" + "---|" * len(_ticks(fill))]
    for name, curve in fill["n_step_mm"].items():
        lines.append(f"| {MODEL_LABELS.get(name, name)} | "
                     + " | ".join(_fmt(curve[n - 1]) for n in _ticks(fill)) + " |")
    return lines


def _ticks(fill) -> list:
    H = len(fill["horizon_frames"])
    return sorted({n for n in (1, 2, 5, 10, 20, 30, 45, 60, H) if n <= H})


def plot_headbob(path: Path, analyses: dict, fps: float, seconds: float = 3.0) -> None:
    """Fig. 3 style: path length and yaw over time per motion, hold shaded grey."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(analyses)
    fig, axes = plt.subplots(2, len(names), figsize=(4 * len(names), 5), squeeze=False)
    for col, name in enumerate(names):
        longest = int(np.argmax([len(s["yaw"]) for s in analyses[name].signals]))
        signals, labels = analyses[name].signals[longest], analyses[name].labels[longest]
        n = min(len(signals["path_length"]), int(seconds * fps))
        t = np.arange(n) / fps
        for row, (signal, unit) in enumerate((("path_length", "mm"), ("yaw", "deg"))):
            ax = axes[row, col]
            series = signals[signal][:n]
            ax.plot(t, series - series[0], "k-", lw=1)
            for a, b in stretches(labels[signal][:n], HOLD):
                ax.axvspan(a / fps, b / fps, color="0.8", lw=0)
            ax.set_title(f"{name}: {signal}")
            ax.set_ylabel(unit)
            ax.set_xlabel("s")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_nstep(path: Path, fill: dict, fps: float) -> None:
    """Fig. 5: N-step right-foot error against horizon."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, curve in fill["n_step_mm"].items():
        ax.plot(fill["horizon_frames"], curve, label=MODEL_LABELS.get(name, name))
    ax.set_xlabel(f"prediction step N (frames at {fps:g} fps)")
    ax.set_ylabel("right-foot error (mm)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(out_dir: str | Path, report: dict, figures: dict) -> dict:
    """Write report.json, report.md and the figures into ``out_dir`` (parents created).

    A model report has every section (``realism_hist.png``, ``fig3_headbob.png``,
    ``fig5_nstep.png``/``.json``); a bundle report (``vpigeon evaluate --bundle``)
    has realism and 1-step fill-in only (``realism_hist.png``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = dict(report)
    if "head_bob" in report:
        report["head_bob_ratio"] = ratios(report["head_bob"])
    report = _clean(report)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "report.md").write_text(markdown(report))
    if "realism" in figures:
        plot_histograms(out / "realism_hist.png", figures["realism"])
    if "head_bob" in report:
        (out / "fig5_nstep.json").write_text(json.dumps(
            {"horizon_frames": report["fill_in"]["horizon_frames"],
             "n_step_mm": report["fill_in"]["n_step_mm"]}, indent=2) + "\n")
        plot_headbob(out / "fig3_headbob.png", figures["analyses"], figures["fps"])
        plot_nstep(out / "fig5_nstep.png", report["fill_in"], figures["fps"])
    return report
