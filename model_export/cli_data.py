"""``vpigeon synth``, ``vpigeon convert`` and ``vpigeon info``: the data commands."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from model_export.cli_options import add_source_options, check_out_file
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
    add_source_options(ap)
    ap.add_argument("--fps", type=float, help="resample to this frame rate")
    ap.add_argument("--out", required=True, help="container to write (.npz)")
    return ap


def _info_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vpigeon info", description="Summarise a mocap file.")
    ap.add_argument("file", help=".npz container, or .bvh/.c3d with --segments/--markers")
    add_source_options(ap)
    return ap


def _check_out(path: str) -> Path:
    """The container path to write: ``.npz``; its folder is created (parents made)."""
    return check_out_file(Path(path), ".npz")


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


def describe_source(path: Path) -> str | None:
    """What a BVH or C3D file holds before any map is given: joints or marker labels.

    Returns None for other files (a container needs no map).
    """
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        from model_export.bvh import _fps_from_frame_time, read_header
        header = read_header(path)
        depth: list[int] = []
        for j in header.joints:
            depth.append(0 if j.parent < 0 else depth[j.parent] + 1)
        lines = [f"source:    {path} (BVH, no --segments given)",
                 f"frames:    {header.n_frames} ({header.n_frames * header.frame_time:.1f} s)",
                 f"fps:       {_fps_from_frame_time(header.frame_time):g}",
                 f"joints:    {len(header.joints)}"]
        lines += [f"  {'  ' * min(d, 20)}{j.name} ({len(j.channels)} channels)"
                  for j, d in zip(header.joints, depth)]
        lines.append("map:       pass --segments body=JOINT,head=JOINT,left_foot=JOINT,right_foot=JOINT")
        return "\n".join(lines)
    if suffix == ".c3d":
        from model_export.c3d_io import read_summary
        labels, n_frames, rate, unit = read_summary(path)
        return "\n".join([f"source:    {path} (C3D, no --markers given)",
                          f"frames:    {n_frames} ({n_frames / rate:.1f} s)", f"fps:       {rate:g}",
                          f"units:     {unit}", f"markers:   {len(labels)}",
                          *(f"  {label}" for label in labels),
                          "map:       pass --markers 'body=M1,M2,M3;head=...;left_foot=...;right_foot=...'"])
    return None


def run_info(argv: list[str]) -> int:
    """``vpigeon info FILE``: a summary; for BVH/C3D without a map, the joints or markers."""
    args = _info_parser().parse_args(argv)
    path = Path(args.file)
    if args.segments is None and args.markers is None and path.is_file():
        listing = describe_source(path)
        if listing is not None:
            print(listing)
            return 0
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
