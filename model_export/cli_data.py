"""``vpigeon synth``, ``vpigeon convert`` and ``vpigeon info``: the data commands."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from model_export.container import MocapData, save
from model_export.io import load_any
from vpigeon.errors import DataFormatError


def _synth_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vpigeon synth", description="Generate a synthetic walking pigeon (120 fps).")
    ap.add_argument("--frames", type=int, required=True, help="number of frames in all")
    ap.add_argument("--seed", type=int, default=0, help="random seed (the output is deterministic per seed)")
    ap.add_argument("--out", required=True, help="container to write (.npz)")
    ap.add_argument("--c3d", help="also write the noisy, occluded markers as this C3D file")
    ap.add_argument("--bvh", help="also write the measured segment poses as this BVH file (metres, y up)")
    ap.add_argument("--params", help="synth parameter TOML (default: model_export/synth_params.toml)")
    return ap


def _convert_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vpigeon convert", description="Convert BVH, C3D or a container to a container.")
    ap.add_argument("input", help="input file (.bvh, .c3d or .npz)")
    _add_source_options(ap)
    ap.add_argument("--fps", type=float, help="resample to this frame rate")
    ap.add_argument("--out", required=True, help="container to write (.npz)")
    return ap


def _info_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vpigeon info", description="Summarise a mocap file.")
    ap.add_argument("file", help=".npz container, or .bvh/.c3d with --segments/--markers")
    _add_source_options(ap)
    return ap


def _add_source_options(ap: argparse.ArgumentParser) -> None:
    """The options that say how to read a BVH or C3D file (shared by convert and info)."""
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--segments", help="BVH joints: body=Hips,head=Head,left_foot=LeftFoot,right_foot=RightFoot")
    group.add_argument("--markers", help="C3D markers, >= 3 per segment (origin, +x, +y side, ...): body=A+B+C,...")
    ap.add_argument("--bvh-units", default="m", choices=("m", "cm", "mm", "in"), help="BVH length unit (default m)")
    ap.add_argument("--bvh-up", default="y", choices=("y", "z"), help="BVH up axis (default y)")


def _check_out(path: str) -> Path:
    out = Path(path)
    if out.suffix.lower() != ".npz":
        raise DataFormatError(f"{out}: the container must be written as .npz", hint="name the output FILE.npz")
    if not out.parent.is_dir():
        raise DataFormatError(f"{out}: folder {out.parent} does not exist", hint="create the folder first")
    return out


def run_synth(argv: list[str]) -> int:
    """``vpigeon synth --frames N --seed S --out FILE [--c3d FILE] [--bvh FILE]``."""
    from model_export.synth import load_params, synthesize, write_exports

    args = _synth_parser().parse_args(argv)
    out = _check_out(args.out)
    started = time.perf_counter()
    result = synthesize(args.frames, args.seed, load_params(args.params))
    save(out, result.data)
    write_exports(result, args.c3d, args.bvh)
    print(f"wrote {out}: {result.data.n_frames} frames in {result.data.n_sequences} sequences "
          f"({time.perf_counter() - started:.1f} s)")
    for extra in (args.c3d, args.bvh):
        if extra:
            print(f"wrote {extra}")
    return 0


def run_convert(argv: list[str]) -> int:
    """``vpigeon convert INPUT [--segments MAP | --markers MAP] [--fps F] --out FILE.npz``."""
    args = _convert_parser().parse_args(argv)
    out = _check_out(args.out)
    data = load_any(args.input, segments=args.segments, markers=args.markers, fps=args.fps,
                    bvh_units=args.bvh_units, bvh_up=args.bvh_up)
    save(out, data)
    print(f"wrote {out}: {data.n_frames} frames at {data.fps:g} fps, {data.n_sequences} sequence(s), "
          f"{100 * data.missing_fraction():.1f}% missing")
    return 0


def describe(data: MocapData) -> str:
    """The text ``vpigeon info`` prints."""
    lines = [f"source:    {data.source}",
             f"frames:    {data.n_frames} ({data.n_frames / data.fps:.1f} s)",
             f"fps:       {data.fps:g}",
             f"segments:  {', '.join(data.segments)}",
             f"missing:   {100 * data.missing_fraction():.2f}% of values"]
    per_segment = 1.0 - data.mask.reshape(data.n_frames, 4, 6).all(axis=2).mean(axis=0)
    lines.append("           by segment (frames with any dim missing): "
                 + ", ".join(f"{s} {100 * f:.1f}%" for s, f in zip(data.segments, per_segment)))
    bounds = data.sequence_bounds()
    lines.append(f"sequences: {len(bounds)}")
    for i, (a, b) in enumerate(bounds[:20]):
        lines.append(f"  {i:3d}: frames {a}-{b - 1} ({b - a} frames, {(b - a) / data.fps:.1f} s)")
    if len(bounds) > 20:
        lines.append(f"  ... {len(bounds) - 20} more")
    if data.phase is not None:
        known = data.phase >= 0
        hold = float(np.mean(data.phase[known] == 0)) if known.any() else 0.0
        lines.append(f"phase:     labelled ({100 * hold:.1f}% hold of labelled frames)")
    lines.append(f"world:     {'stored' if data.world_pos_mm is not None else 'not stored'}")
    return "\n".join(lines)


def run_info(argv: list[str]) -> int:
    """``vpigeon info FILE``."""
    args = _info_parser().parse_args(argv)
    data = load_any(args.file, segments=args.segments, markers=args.markers,
                    bvh_units=args.bvh_units, bvh_up=args.bvh_up)
    print(describe(data))
    return 0


_RUNNERS = {"synth": run_synth, "convert": run_convert, "info": run_info}


def main(argv: list[str]) -> int:
    """Entry point: ``argv[0]`` is the command name (synth, convert or info)."""
    name, rest = argv[0], list(argv[1:])
    if name not in _RUNNERS:
        raise DataFormatError(f"cli_data: unknown command {name!r}", hint="use synth, convert or info")
    return _RUNNERS[name](rest)
