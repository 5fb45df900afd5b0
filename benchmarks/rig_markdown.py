"""Markdown tables of ``vpigeon bench --json`` results (for docs/performance.md).

``python -m benchmarks.rig_markdown RESULT.json ...`` prints three tables:
the summary per run and variant (drops, present lateness, pulse -> edge, CPU,
memory), the per-stage percentiles, and the ours/serial ratios.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from benchmarks import report


def _f(v, digits: int = 0) -> str:
    return "–" if v is None else f"{v:,.{digits}f}"


def _stat(s: dict, keys=("median_us", "p99_us", "p99_9_us", "max_us")) -> str:
    return " / ".join(_f(s.get(k)) for k in keys)


def _runs(results: list[dict]):
    for res in results:
        spec = res["spec"]
        what = (f"{spec['mode']} {spec['resolution']}, {spec['seconds']:g} s, load {spec['load']}, "
                f"{spec['device']}, fifo {spec.get('fifo', '?')}"
                + (f", kworkers FIFO {spec['kernel_workers']}" if spec.get("kernel_workers") else ""))
        for name, v in res["variants"].items():
            yield res, what, name, v


def summary_table(results: list[dict]) -> str:
    rows = ["| run | variant | frames | dropped (reasons) | late | present lateness µs median / p99 / "
            "p99.9 / max | pulse → edge µs median / p99 / p99.9 / max | loop CPU/frame µs (median) | "
            "CPU/frame µs, all processes | peak RSS MiB | RSS growth after warm-up MiB |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for res, what, name, v in _runs(results):
        m = v["memory"]
        growth = m["growth_after_warmup_bytes"]
        reasons = ", ".join(f"{k} {n}" for k, n in v["dropped"].get("by_reason", {}).items())
        pct = 100 * v["dropped"]["loop_skipped"] / max(v["frames"], 1)
        rows.append(f"| {what} | {name} | {v['frames']} | {v['dropped']['loop_skipped']} = {pct:.2f} %"
                    f"{f' ({reasons})' if reasons else ''} | {v.get('late', '–')} | "
                    f"{_stat(v['present_lateness'])} | {_stat(v['pulse_to_edge'])} | "
                    f"{_f(v['cpu_per_frame']['median_us'])} | "
                    f"{_f(v['cpu_per_frame'].get('processes_mean_us'))} | {m['peak_rss_bytes'] / 2**20:.0f} | "
                    f"{'–' if growth is None else f'{growth / 2**20:+.2f}'} |")
    return "\n".join(rows)


def stage_table(results: list[dict]) -> str:
    rows = ["| run | variant | stage | µs median / p99 / p99.9 / max |", "|---|---|---|---|"]
    for res, what, name, v in _runs(results):
        for stage, st in v["stages"].items():
            rows.append(f"| {what} | {name} | {stage} | {_stat(st)} |")
    return "\n".join(rows)


def ratio_table(results: list[dict]) -> str:
    figs = ("present_lateness", "wake_lateness", "pulse_to_edge", "cpu_per_frame")
    rows = ["| run | ratio | " + " | ".join(f"{f} (median, p99.9)" for f in figs) + " | dropped fraction |",
            "|---|---|" + "---|" * (len(figs) + 1)]
    for res in results:
        spec = res["spec"]
        what = f"{spec['mode']} {spec['resolution']}, load {spec['load']}"
        for name, r in res["ratios"].items():
            drop = _f(report.drop_ratio(res["variants"], name), 3)  # also for results of older versions
            cells = [f"{_f(r[f]['median_us'], 3)}, {_f(r[f]['p99_9_us'], 3)}" for f in figs]
            rows.append(f"| {what} | {name} | " + " | ".join(cells) +
                        f" | {drop} |")
    return "\n".join(rows)


def main(argv: list[str]) -> int:
    results = [json.loads(Path(p).read_text()) for p in argv[1:]]
    print(summary_table(results), stage_table(results), ratio_table(results), sep="\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
