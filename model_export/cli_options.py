"""Command-line options and output checks shared by every ``model_export`` command.

One place for: how a BVH or C3D source is described (``--segments``,
``--markers``, ``--bvh-units``, ``--bvh-up``), and how an output folder or
file is checked and created (parents made; an existing file where a folder
is wanted, or a folder where a file is wanted, is an error with a hint).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vpigeon.errors import DataFormatError

#: the length units and up axes the BVH importer understands
BVH_UNITS = ("m", "cm", "mm", "in")
BVH_UP = ("y", "z")


def add_bvh_options(ap: argparse.ArgumentParser) -> None:
    """``--bvh-units`` and ``--bvh-up`` (a BVH file states neither)."""
    ap.add_argument("--bvh-units", default="m", choices=BVH_UNITS,
                    help="BVH length unit (default m, as Blender writes)")
    ap.add_argument("--bvh-up", default="y", choices=BVH_UP, help="BVH up axis (default y)")


def add_source_options(ap: argparse.ArgumentParser) -> None:
    """``--segments`` | ``--markers`` and the BVH options (convert, info)."""
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--segments", help="BVH joints: body=Hips,head=Head,left_foot=LeftFoot,right_foot=RightFoot")
    group.add_argument("--markers", help="C3D markers, >= 3 per segment (origin, +x, +y side, ...): "
                       "body=B1,B2,B3;head=H1,H2,H3;... or body=B1+B2+B3,head=...")
    add_bvh_options(ap)


def check_out_dir(path: Path, flag: str = "--out") -> Path:
    """Create output folder ``path`` with its parents; error if a file is in the way."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists() and not p.is_dir():
            raise DataFormatError(f"{flag} {path}: {p} exists and is a file, not a folder",
                                  hint=f"pass a folder path to {flag}, or move the file away")
    path.mkdir(parents=True, exist_ok=True)
    return path


def check_out_file(path: Path, suffix: str, flag: str = "--out") -> Path:
    """Check output file ``path`` (suffix, not a folder) and create its parent folders."""
    path = Path(path)
    if path.suffix.lower() != suffix:
        raise DataFormatError(f"{flag} {path}: the file must be written as {suffix}",
                              hint=f"name the output FILE{suffix}")
    if path.is_dir():
        raise DataFormatError(f"{flag} {path}: is a folder", hint=f"pass a file path to {flag}")
    check_out_dir(path.parent, flag)
    return path
