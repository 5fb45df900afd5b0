"""Render time per frame of the headless target (``vpigeon bench render`` once registered).

For each resolution and MSAA setting, after ``--warmup`` frames:

- ``draw_ms``: :meth:`HeadlessTarget.draw` alone (CPU: bone update, buffer
  write, GL command submission);
- ``draw_finish_ms``: ``draw`` + ``present`` (``ctx.finish()``), i.e. the frame
  is complete on the GPU — what the rig loop's render stage costs headless;
- ``readback_ms``: :meth:`HeadlessTarget.read_pixels` (MSAA resolve + glReadPixels
  + copy), timed separately after a finished frame.

Poses change every frame (a head bob), so every frame re-uploads its bones.
On llvmpipe (Mesa's CPU rasteriser) the numbers measure this machine's CPU,
which may be shared: compare numbers of one run only.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _stats_ms(samples_ns: list[int]) -> dict:
    a = np.asarray(samples_ns, float) / 1e6
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _pose_cycle(n: int):
    from controller.render.poses import LocalPart, compose_pose

    return [compose_pose(head=LocalPart((70.0 + 12.0 * np.sin(2 * np.pi * k / n), 0.0, 84.0)))
            for k in range(n)]


def measure(size_px: tuple[int, int], samples: int, frames: int, warmup: int = 10) -> dict:
    """Time ``frames`` frames at ``size_px`` with ``samples`` MSAA; returns stats in ms."""
    from controller.render.headless import HeadlessTarget
    from controller.render.scene import RenderSettings

    poses = _pose_cycle(60)
    draw, full, readback = [], [], []
    with HeadlessTarget(size_px, RenderSettings(samples=samples)) as target:
        for k in range(warmup):
            target.draw(*poses[k % 60], k % 2 == 0)
            target.present()
        for k in range(frames):
            t0 = time.perf_counter_ns()
            target.draw(*poses[k % 60], k % 2 == 0)
            t1 = time.perf_counter_ns()
            target.present()
            t2 = time.perf_counter_ns()
            target.read_pixels()
            t3 = time.perf_counter_ns()
            draw.append(t1 - t0)
            full.append(t2 - t0)
            readback.append(t3 - t2)
        renderer = target.ctx.info["GL_RENDERER"]
        used_samples = target.samples
    return {"size_px": list(size_px), "samples": used_samples, "frames": frames,
            "renderer": renderer, "draw_ms": _stats_ms(draw),
            "draw_finish_ms": _stats_ms(full), "readback_ms": _stats_ms(readback)}


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=argv[0] if argv else "render_speed",
                                description="headless render time per frame")
    p.add_argument("--frames", type=int, default=200, help="timed frames per case (200)")
    p.add_argument("--resolutions", default="1280x720,1920x1080", help="comma-separated WxH")
    p.add_argument("--samples", default="0,4", help="comma-separated MSAA sample counts (0,4)")
    p.add_argument("--json", help="also write the results to this JSON file")
    return p.parse_args(argv[1:])


def main(argv: list[str]) -> int:
    """Run the benchmark; ``argv[0]`` is the command name. Prints a table."""
    args = _parse(argv)
    sizes = [tuple(int(v) for v in r.split("x")) for r in args.resolutions.split(",")]
    results = [measure(size, int(s), args.frames) for size in sizes
               for s in args.samples.split(",")]
    print(f"renderer: {results[0]['renderer']}; {args.frames} frames per case; ms")
    print(f"{'size':>10} {'msaa':>4} | {'draw med':>8} {'p99':>6} | {'draw+finish med':>15} "
          f"{'p99':>6} {'max':>6} | {'readback med':>12} {'p99':>6}")
    for r in results:
        d, f, b = r["draw_ms"], r["draw_finish_ms"], r["readback_ms"]
        print(f"{r['size_px'][0]:>5}x{r['size_px'][1]:<4} {r['samples']:>4} | {d['median']:8.2f} "
              f"{d['p99']:6.2f} | {f['median']:15.2f} {f['p99']:6.2f} {f['max']:6.2f} | "
              f"{b['median']:12.2f} {b['p99']:6.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv))
