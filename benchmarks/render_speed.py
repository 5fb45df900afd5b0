"""Render time per frame of the headless target (``vpigeon bench render``).

For each resolution, MSAA setting and redraw path (``dirty``: only the bird's
rectangle now ∪ last frame, the default; ``full``: the whole framebuffer every
frame), after ``--warmup`` frames of a bird pacing to and fro (150 mm/s along x,
head bobbing at 2.5 Hz, 120 frames/s):

- ``draw_ms``: :meth:`HeadlessTarget.draw` alone (CPU: bone update, buffer
  write, GL command submission; on llvmpipe also vertex shading and binning);
- ``draw_finish_ms``: ``draw`` + ``present`` (``ctx.finish()``), i.e. the frame
  is complete — what the rig loop's render stage costs headless;
- ``cpu_ms``: process CPU time (all threads, llvmpipe's included) of ``draw`` +
  ``present``; less sensitive than wall time to other processes on the machine;
- ``readback_ms``: :meth:`HeadlessTarget.read_pixels`, timed on every
  ``--readback-every``-th frame only (the rig never reads back).

Statistics: median, p99, p99.9 and max in ms. On llvmpipe (Mesa's CPU
rasteriser) the numbers measure this machine's CPU, which may be shared:
compare numbers of one run only. llvmpipe's thread count is ``LP_NUM_THREADS``
(set it in the environment before the run; it is printed with the results).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from vpigeon.cliutil import ArgumentParser

PATHS = ("dirty", "full")


def _stats_ms(samples_ns: list[int]) -> dict:
    a = np.asarray(samples_ns, float) / 1e6
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "p99.9": float(np.percentile(a, 99.9)), "max": float(a.max())}


def walk_poses(n: int, fps: float = 120.0):
    """``n`` world poses of a bird pacing between x = -150 and +150 mm at 150 mm/s, head bobbing."""
    from controller.render.poses import LocalPart, compose_pose

    poses = []
    for k in range(n):
        t = k / fps
        phase = t % 4.0                      # 2 s out along +x, 2 s back
        x_mm, heading = (-150.0 + 150.0 * phase, 0.0) if phase < 2.0 else \
            (150.0 - 150.0 * (phase - 2.0), 180.0)
        bob = 12.0 * np.sin(2 * np.pi * 2.5 * t)
        poses.append(compose_pose((x_mm, 0.0), heading,
                                  head=LocalPart((70.0 + bob, 0.0, 84.0), 0.0, 4.0)))
    return poses


def measure(size_px: tuple[int, int], samples: int, path: str, frames: int, warmup: int = 20,
            readback_every: int = 10) -> dict:
    """Time ``frames`` frames; returns the case and its statistics in ms."""
    from controller.render.headless import HeadlessTarget
    from controller.render.scene import RenderSettings

    poses = walk_poses(warmup + frames)
    draw, full, cpu, readback = [], [], [], []
    settings = RenderSettings(samples=samples, dirty_rect=(path == "dirty"))
    with HeadlessTarget(size_px, settings) as target:
        for k in range(warmup):
            target.draw(*poses[k], k % 2 == 0)
            target.present()
        for _ in range(3):              # compile the resolve/readback path, warm its buffers
            target.read_pixels()
        for k in range(warmup, warmup + frames):
            c0, t0 = time.process_time_ns(), time.perf_counter_ns()
            target.draw(*poses[k], k % 2 == 0)
            t1 = time.perf_counter_ns()
            target.present()
            t2, c2 = time.perf_counter_ns(), time.process_time_ns()
            draw.append(t1 - t0)
            full.append(t2 - t0)
            cpu.append(c2 - c0)
            if (k - warmup) % readback_every == 0:
                target.read_pixels()
                readback.append(time.perf_counter_ns() - t2)
        renderer = target.ctx.info["GL_RENDERER"]
        used_samples = target.samples
    return {"size_px": list(size_px), "samples": used_samples, "path": path, "frames": frames,
            "renderer": renderer, "lp_num_threads": os.environ.get("LP_NUM_THREADS", "default"),
            "draw_ms": _stats_ms(draw), "draw_finish_ms": _stats_ms(full),
            "cpu_ms": _stats_ms(cpu), "readback_ms": _stats_ms(readback)}


def _parse(argv: list[str]) -> argparse.Namespace:
    p = ArgumentParser(prog=argv[0] if argv else "render_speed",
                                description="headless render time per frame")
    p.add_argument("--frames", type=int, default=600, help="timed frames per case (600)")
    p.add_argument("--warmup", type=int, default=20, help="untimed frames first (20)")
    p.add_argument("--resolutions", default="1280x720,1920x1080", help="comma-separated WxH")
    p.add_argument("--samples", default="0", help="comma-separated MSAA sample counts (0)")
    p.add_argument("--paths", default="dirty,full", help="comma-separated: dirty, full")
    p.add_argument("--readback-every", type=int, default=10, help="read back every Nth frame (10)")
    p.add_argument("--json", help="also write the results to this JSON file")
    args = p.parse_args(argv[1:])
    unknown = set(args.paths.split(",")) - set(PATHS)
    if unknown:
        p.error(f"unknown --paths {', '.join(sorted(unknown))}; choose from {', '.join(PATHS)}")
    return args


def format_table(results: list[dict]) -> str:
    """Plain-text table: one row per case, median / p99 / p99.9 / max of each measure (ms)."""
    head = (f"{'size':>10} {'msaa':>4} {'path':>5} | {'draw+finish med':>15} {'p99':>6} "
            f"{'p99.9':>6} {'max':>6} | {'cpu med':>7} {'p99':>6} | {'draw med':>8} | "
            f"{'readback med':>12}")
    lines = [head]
    for r in results:
        f, c = r["draw_finish_ms"], r["cpu_ms"]
        lines.append(f"{r['size_px'][0]:>5}x{r['size_px'][1]:<4} {r['samples']:>4} {r['path']:>5} | "
                     f"{f['median']:15.2f} {f['p99']:6.2f} {f['p99.9']:6.2f} {f['max']:6.2f} | "
                     f"{c['median']:7.2f} {c['p99']:6.2f} | {r['draw_ms']['median']:8.2f} | "
                     f"{r['readback_ms']['median']:12.2f}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    """Run the benchmark; ``argv[0]`` is the command name. Prints a table."""
    args = _parse(argv)
    sizes = [tuple(int(v) for v in r.split("x")) for r in args.resolutions.split(",")]
    results = [measure(size, int(s), path, args.frames, args.warmup, args.readback_every)
               for size in sizes for s in args.samples.split(",") for path in args.paths.split(",")]
    print(f"renderer: {results[0]['renderer']}; LP_NUM_THREADS={results[0]['lp_num_threads']}; "
          f"{args.frames} frames per case; ms")
    print(format_table(results))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv))
