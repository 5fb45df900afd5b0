"""Markdown tables of ``vpigeon bench --json`` results (for docs/performance.md).

``python -m benchmarks.rig_markdown RESULT.json ...`` prints three tables:
the summary per run and variant (drops, lateness, frame work, CPU, memory),
the per-stage percentiles, and the ours/naive ratios.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from benchmarks.report import STAGES


def _f(v, digits: int = 0) -> str:
    return "–" if v is None else f"{v:,.{digits}f}"


def _stat(s: dict, keys=("median_us", "p99_us", "p99_9_us", "max_us")) -> str:
    return " / ".join(_f(s[k]) for k in keys)


def _runs(results: list[dict]):
    for res in results:
        spec = res["spec"]
        what = f"{spec['mode']} {spec['resolution']}, {spec['seconds']:g} s, load {spec['load']}, {spec['device']}"
        for name, v in res["variants"].items():
            yield res, what, name, v


def summary_table(results: list[dict]) -> str:
    rows = ["| run | variant | frames | dropped (loop) | slots without a new frame | overruns | lateness µs "
            "median / p99 / p99.9 / max | lateness after a wait µs median / p99 / p99.9 / max | "
            "frame work µs median / p99 / p99.9 / max | loop CPU/frame µs "
            "(median) | process CPU/frame µs | peak RSS MiB | RSS growth after warm-up MiB |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for res, what, name, v in _runs(results):
        m = v["memory"]
        growth = m["growth_after_warmup_bytes"]
        rows.append(f"| {what} | {name} | {v['frames']} | {v['dropped']['loop_skipped']} | "
                    f"{v['dropped']['grid_slots_without_new_frame']} | {v['overruns']} | "
                    f"{_stat(v['lateness'])} | {_stat(v['lateness_after_wait'])} | "
                    f"{_stat(v['frame_work'])} | {_f(v['cpu_per_frame']['median_us'])} | "
                    f"{_f(v['cpu_per_frame']['process_mean_us'])} | {m['peak_rss_bytes'] / 2**20:.0f} | "
                    f"{'–' if growth is None else f'{growth / 2**20:+.2f}'} |")
    return "\n".join(rows)


def stage_table(results: list[dict]) -> str:
    rows = ["| run | variant | " + " | ".join(f"{s} µs median / p99 / p99.9 / max" for s in STAGES) + " |",
            "|---|---|" + "---|" * len(STAGES)]
    for res, what, name, v in _runs(results):
        rows.append(f"| {what} | {name} | " + " | ".join(_stat(v["stages"][s]) for s in STAGES) + " |")
    return "\n".join(rows)


def ratio_table(results: list[dict]) -> str:
    figs = (*STAGES, "frame_work", "lateness", "lateness_after_wait", "cpu_per_frame")
    rows = ["| run | variant | " + " | ".join(f"{f} (median, p99.9)" for f in figs) + " |",
            "|---|---|" + "---|" * len(figs)]
    for res in results:
        spec = res["spec"]
        what = f"{spec['mode']} {spec['resolution']}, load {spec['load']}"
        for name, r in res["ratios"].items():
            cells = [r["stages"][f] if f in STAGES else r[f] for f in figs]
            rows.append(f"| {what} | {name} | " + " | ".join(
                f"{_f(c['median_us'], 3)}, {_f(c['p99_9_us'], 3)}" for c in cells) + " |")
    return "\n".join(rows)


def main(argv: list[str]) -> int:
    results = [json.loads(Path(p).read_text()) for p in argv[1:]]
    print(summary_table(results), stage_table(results), ratio_table(results), sep="\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
