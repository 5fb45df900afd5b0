"""``vpigeon bench``: the pipelined rig loop against the serial loop, with where every microsecond goes.

Runs, one after the other in this process, for the same resolution, mode and device:

- ``ours``: the real rig loop as ``vpigeon run`` runs it (:mod:`benchmarks.rig_loop`:
  bundled paper-size model in the content process, frames rendered
  ``--render-ahead`` slots ahead, headless EGL target, sync device, session log);
- ``serial``: the same parts with ``loop.render_ahead = 0``, the first-wave
  serial loop (the baseline: ``ratios.ours`` is ours / serial);
- ``naive``: :mod:`benchmarks.naive_loop`, for ``--naive-seconds`` (default 0: not run).

``--mode closedloop`` runs ``closedloop`` (the rig steered by a tracked live
bird, ``--tracker sim|lsl`` at ``--tracker-hz``) and ``open`` (generate, the same
tracker running) instead; :mod:`benchmarks.tracking` adds the sample ->
present latencies and issue 17's target.

``--fifo on`` runs both with the real-time layout (:mod:`controller.realtime`;
only where the OS permits SCHED_FIFO: the JSON says); ``--load N`` runs N
CPU-burning processes (ordinary priority) beside every variant. Output: a
readable table, ``--json FILE`` (every figure, the ratios, the targets of
issue 13, the machine) and a PNG next to it (present lateness histograms and
time series, the period marked).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from benchmarks import report
from benchmarks.devices import DEVICE_KINDS, device_url
from benchmarks.load import CpuBurners, fifo_permitted
from benchmarks.naive_loop import run_naive
from benchmarks.plots import plot_runs
from benchmarks.rig_loop import RunSpec, run_rig
from benchmarks import tracking
from controller.config import TrackingConfig
from controller.schedule import FrameSchedule
from vpigeon.errors import ConfigError

FIFO_PRIORITY = 50


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=30.0, help="rig-loop session length (default 30)")
    p.add_argument("--resolution", default="1280x720", help="WxH of the headless target (default 1280x720)")
    p.add_argument("--mode", choices=("generate", "playback", "closedloop"), default="generate",
                   help="generate, playback + fill-in of a synthetic trial, or closedloop (vs open loop) "
                        "(default generate)")
    p.add_argument("--tracker", choices=tracking.TRACKER_KINDS, default="sim",
                   help="closedloop: the live bird from sim://, or the same through a local LSL stream")
    p.add_argument("--tracker-hz", type=float, default=200.0, help="closedloop: tracker rate (default 200)")
    p.add_argument("--content-lead-us", type=int, default=TrackingConfig.content_lead_us,
                   help=f"closedloop: tracking.content_lead_us (default {TrackingConfig.content_lead_us})")
    p.add_argument("--load", type=int, default=0, help="CPU-burning processes beside the rig (default 0)")
    p.add_argument("--fifo", choices=("off", "on"), default="off",
                   help="the real-time layout (SCHED_FIFO by role) for every variant (default off)")
    p.add_argument("--kernel-workers", type=int, default=0, metavar="PRIORITY",
                   help="with --fifo on: the kernel's kworker threads at SCHED_FIFO PRIORITY during every "
                        "variant (realtime.kernel_workers_priority; default 0: left alone)")
    p.add_argument("--render-ahead", type=int, default=-1,
                   help="frames rendered ahead by the pipelined loop (default -1: the target's, 2 headless, 1 window)")
    p.add_argument("--content", choices=("process", "inline"), default="process",
                   help="the pipelined loop's content source (default: its own process)")
    p.add_argument("--variants", default=None,
                   help="comma-separated variants to run: ours, serial (default both); closedloop: "
                        "closedloop, open (default both)")
    p.add_argument("--serial-seconds", type=float, default=None,
                   help="length of the serial (baseline) run (default: --seconds)")
    p.add_argument("--device", choices=DEVICE_KINDS, default="sim",
                   help="sim:// (in-process) or host (C firmware host build on a pty)")
    p.add_argument("--naive-seconds", type=float, default=0.0,
                   help="also run the naive loop this long (default 0: not run)")
    p.add_argument("--json", help="write every figure to this JSON file (the PNG goes next to it)")
    p.add_argument("--raw", help="also save every per-slot array to this .npz (to recompute figures)")
    p.add_argument("--out", help="folder for the session logs (default: a temporary folder)")
    p.add_argument("--samples", type=int, default=0, help="MSAA samples of both render targets (default 0)")
    p.add_argument("--tracemalloc", action="store_true",
                   help="also trace allocations of the rig run (slows it; growth after warm-up by line)")
    p.add_argument("--trial", help="playback trial (.npz); default: `vpigeon synth` into the work folder")
    p.add_argument("--target", choices=("headless", "window"), default="headless",
                   help="render target of every variant: headless (EGL) or window (fullscreen on "
                        "monitor 0 of $DISPLAY, e.g. an Xvfb started with -screen 0 1280x720x24)")
    return p


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--resolution {text!r} is not WxH", hint="use e.g. --resolution 1280x720") from None
    return w, h


def make_trial(work_dir: Path, frames: int = 2400, seed: int = 3) -> Path:
    """A synthetic playback trial (``vpigeon synth``: feet occluded in ~10 % of frames)."""
    from model_export.cli_data import main as data_main
    work_dir.mkdir(parents=True, exist_ok=True)
    path = work_dir / "trial.npz"
    data_main(["synth", "--frames", str(frames), "--seed", str(seed), "--out", str(path)])
    return path


def machine(gl: dict | None) -> dict:
    """CPU model, cores, GL renderer, load average, versions."""
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numpy
    import onnxruntime
    return {"cpu_model": model, "cpus": os.cpu_count(), "gl": gl, "loadavg": os.getloadavg(),
            "commit": _git_head(),
            "platform": platform.platform(), "python": platform.python_version(),
            "numpy": numpy.__version__, "onnxruntime": onnxruntime.__version__}


def _git_head() -> str | None:
    """The checked-out commit of this source tree (None outside a git checkout)."""
    import subprocess
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None


def bundle_info() -> dict:
    """Which bundled model ran: layers, sizes, the model hash (``controller/default_bundle/bundle.json``)."""
    from controller.config import DEFAULT_BUNDLE
    b = json.loads((DEFAULT_BUNDLE / "bundle.json").read_text())
    return {"dir": str(DEFAULT_BUNDLE), "layers": b.get("layers"), "dims": b.get("dims"),
            "model_sha256": b.get("model_sha256"), "weights_dtype": b.get("weights_dtype")}


def _variants(args) -> list[tuple[str, int]]:
    """(name, render_ahead) of each variant asked for."""
    if args.mode == "closedloop":
        table = {"closedloop": args.render_ahead, "open": args.render_ahead}
    else:
        table = {"ours": args.render_ahead, "serial": 0}
    names = [n.strip() for n in (args.variants or ",".join(table)).split(",") if n.strip()]
    unknown = [n for n in names if n not in table]
    if unknown or not names:
        raise ConfigError(f"--variants {args.variants!r}: unknown {', '.join(unknown) or 'empty list'}",
                          hint=f"use --variants {','.join(table)} (or one of them)")
    return [(n, table[n]) for n in names]


def run_all(args, work_dir: Path) -> tuple[dict, dict, dict]:
    """Run every variant; returns (raw runs, summaries, run info)."""
    size = parse_resolution(args.resolution)
    trial = Path(args.trial) if args.trial else (make_trial(work_dir) if args.mode == "playback" else None)
    warmup_s = min(120.0, args.seconds / 5)  # 10-minute runs: growth between minute 2 and minute 10
    permitted = fifo_permitted(FIFO_PRIORITY)
    prio = FIFO_PRIORITY if args.fifo == "on" and permitted is True else 0
    runs, info = {}, {"fifo_permitted": permitted, "fifo": args.fifo, "loop_priority": prio,
                      "warmup_s": warmup_s, "naive_seconds": args.naive_seconds,
                      "x_display": os.environ.get("DISPLAY") if args.target == "window" else None}
    if args.fifo == "on" and permitted is not True:
        info["fifo_refused"] = f"SCHED_FIFO not permitted ({permitted}); ran with ordinary scheduling"
    variants = _variants(args)
    closed = args.mode == "closedloop"
    with CpuBurners(args.load), device_url(args.device) as url, \
            (tracking.tracker_url(args.tracker, args.tracker_hz) if closed else contextlib.nullcontext("")) as track:
        info["sync_url"], info["tracking_url"] = url, track
        for name, ahead in variants:
            mode = ("closedloop" if name == "closedloop" else "generate") if closed else args.mode
            seconds = args.serial_seconds if name == "serial" and args.serial_seconds else args.seconds
            spec = RunSpec(seconds, size, mode, trial, url, prio, ahead, samples=args.samples,
                           trace_memory=args.tracemalloc, content=args.content, target=args.target,
                           tracking_url=track, content_lead_us=args.content_lead_us,
                           kernel_workers_priority=args.kernel_workers if prio else 0)
            runs[name] = run_rig(spec, work_dir / name, min(warmup_s, seconds / 5))
        info["gl"] = next(iter(runs.values()))["totals"]["render"] if runs else None
    if args.naive_seconds > 0:
        with CpuBurners(args.load), device_url(args.device) as url:
            runs["naive"] = run_naive(args.naive_seconds, size, args.mode, _load_trial(trial), url,
                                      work_dir / "naive", samples=args.samples,
                                      warmup_s=min(5.0, args.naive_seconds / 5))
    period = FrameSchedule(0, 120.0).period_ns
    summaries = {name: report.summarize(r, period) for name, r in runs.items()}
    for name, r in runs.items():
        if "track" in r:
            summaries[name]["closed_loop"] = tracking.closed_loop_figures(r)
    return runs, summaries, info


def _load_trial(trial):
    if trial is None:
        return None
    from controller.trial import load_trial
    return load_trial(trial)


def build_report(args, argv: list[str], summaries: dict, info: dict) -> dict:
    rig_names = [n for n in summaries if n != "naive"]
    ratios = {name: report.ratios(summaries[mine], summaries[base])
              for name, (mine, base) in report.RATIO_PAIRS.items() if mine in summaries and base in summaries}
    if "naive" in summaries:
        ratios.update({f"{n}_vs_naive": report.ratios(summaries[n], summaries["naive"]) for n in rig_names})
    return {
        "format": "vpigeon-bench-rig", "version": 2, "command": " ".join(argv),
        "spec": {"seconds": args.seconds, "serial_seconds": args.serial_seconds or args.seconds,
                 "resolution": args.resolution, "mode": args.mode,
                 "load": args.load, "device": args.device, "rate_hz": 120.0, "samples": args.samples,
                 "fifo": args.fifo, "render_ahead": args.render_ahead, "content": args.content,
                 "kernel_workers": args.kernel_workers, "target": args.target, "x_display": info.get("x_display"),
                 **({"tracker": args.tracker, "tracker_hz": args.tracker_hz,
                     "content_lead_us": args.content_lead_us} if args.mode == "closedloop" else {})},
        "machine": machine(info.get("gl")), "bundle": bundle_info(), "info": info, "variants": summaries,
        "ratios": ratios, "targets": {n: {**report.targets(summaries[n]),
                                          **(tracking.closed_loop_targets(summaries[n]) if n == "closedloop" else {})}
                                      for n in rig_names},
    }


def main(argv: list[str]) -> int:
    args = _parser(argv[0] if argv else "vpigeon bench").parse_args(argv[1:])
    started = time.strftime("%Y%m%d-%H%M%S")
    with tempfile.TemporaryDirectory(prefix="vpigeon-bench-") as tmp:
        work_dir = Path(args.out) if args.out else Path(tmp)
        runs, summaries, info = run_all(args, work_dir)
        result = build_report(args, argv, summaries, info)
        label = f"{args.mode} {args.resolution} load {args.load} device {args.device} target {args.target}"
        sched = FrameSchedule(0, 120.0)
        json_path = Path(args.json) if args.json else None
        png = (json_path.with_suffix(".png") if json_path else
               Path(f"bench-{args.mode}-{args.resolution}-{started}.png"))
        result["png"] = str(plot_runs(runs, sched.period_ns, label, png))
    serial = summaries.get("serial")
    for name, s in summaries.items():
        if name == "naive":
            continue
        base, base_name = (serial, "serial") if name == "ours" else (summaries.get("open"), "open")
        base = base if name in ("ours", "closedloop") else None
        print(report.format_table(f"{name}: {label}", s, base, result["ratios"].get(name), base_name=base_name))
        print("\n".join(tracking.format_lines(s)))
        print("targets:", json.dumps(result["targets"][name]))
    if "naive" in summaries:
        print(report.format_table(f"naive: {label} ({info['naive_seconds']:g} s)", summaries["naive"]))
    print(f"SCHED_FIFO permitted: {info['fifo_permitted']}; GL: {(info.get('gl') or {}).get('renderer')}")
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2))
        print(f"wrote {json_path}")
    print(f"wrote {result['png']}")
    if args.raw:
        save_raw(Path(args.raw), runs)
        print(f"wrote {args.raw}")
    return 0


def save_raw(path: Path, runs: dict) -> None:
    """Every per-slot array of every variant, as ``VARIANT.KEY`` (stages as ``VARIANT.stage.NAME``)."""
    import numpy as np
    arrays = {}
    for name, run in runs.items():
        for key, value in run.items():
            if isinstance(value, np.ndarray):
                arrays[f"{name}.{key}"] = value
        for stage, value in run["stages"].items():
            arrays[f"{name}.stage.{stage}"] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
