"""BVH (Biovision hierarchy) import and export.

Import handles any skeleton and any channel order: joint rotations compose
in the order their channels are listed (``Zrotation Xrotation Yrotation``
means ``R = Rz @ Rx @ Ry``, angles in degrees), and forward kinematics gives
each joint's world pose. A segment map names the joint of each segment, e.g.
``body=Hips,head=Head,left_foot=LeftFoot,right_foot=RightFoot``.

Conventions (a BVH file states neither units nor axes, so they are options):

* ``units``: the file's length unit, ``m`` (default, as Blender writes),
  ``cm``, ``mm`` or ``in``; lengths are scaled to mm.
* ``up``: ``y`` (default, the BVH convention: y up, the character facing +z,
  its left +x) or ``z`` (already vpigeon's axes: z up, x forward, y left).
  For ``y`` the axes map BVH (x, y, z) -> vpigeon (y, z, x).
* Position channels of the root are added to its OFFSET; position channels
  of any other joint replace its OFFSET (they hold the full local
  translation, as Blender writes them).
* A segment's frame is its joint's frame; in the BVH rest pose (all channels
  zero) every segment frame is aligned with the vpigeon world axes.

A BVH file holds one take, so it imports as one sequence, fully observed.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from controller.kinematics import N_SEGMENTS, SEGMENTS
from model_export.container import MocapData
from model_export.io import from_world_poses, unknown_names_error
from vpigeon.errors import DataFormatError

UNITS_TO_MM = {"m": 1000.0, "cm": 10.0, "mm": 1.0, "in": 25.4}
#: vpigeon axes from BVH axes for ``up="y"``: rows are vpigeon x, y, z
_Y_UP_TO_WORLD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


@dataclass
class Joint:
    """One BVH joint: name, parent index (-1 for the root), offset, channels."""

    name: str
    parent: int
    offset: np.ndarray
    channels: list[str] = field(default_factory=list)
    first_column: int = 0


#: files larger than this are refused before reading (the motion table is held in memory)
MAX_BVH_BYTES = 1 << 30


class _Tokens:
    """Whitespace tokens of the hierarchy with their line numbers."""

    def __init__(self, lines: list[str], path: Path):
        self.items = [(tok, n + 1) for n, line in enumerate(lines) for tok in line.split()]
        self.i = 0
        self.path = path

    def line(self) -> int:
        return self.items[min(self.i, len(self.items) - 1)][1] if self.items else 1

    def next(self, expect: str | None = None) -> str:
        if self.i >= len(self.items):
            raise DataFormatError(f"{self.path}: line {self.line()}: file ends inside the HIERARCHY (truncated)")
        tok, line = self.items[self.i]
        self.i += 1
        if expect is not None and tok != expect:
            raise DataFormatError(f"{self.path}: line {line}: expected {expect!r}, found {tok!r}")
        return tok

    def number(self) -> float:
        line = self.items[min(self.i, len(self.items) - 1)][1] if self.items else 1
        tok = self.next()
        try:
            value = float(tok)
        except ValueError:
            raise DataFormatError(f"{self.path}: line {line}: expected a number, found {tok!r}") from None
        if not math.isfinite(value):
            raise DataFormatError(f"{self.path}: line {line}: value {tok!r} is not finite")
        return value


def _open_joint(tokens: _Tokens, name: str, parent: int, joints: list[Joint]) -> int:
    """Read ``{ OFFSET x y z`` of a joint, append it; returns its index."""
    tokens.next("{")
    tokens.next("OFFSET")
    joints.append(Joint(name, parent, np.array([tokens.number() for _ in range(3)])))
    return len(joints) - 1


def _channels(tokens: _Tokens, joint: Joint, line: int) -> None:
    count = tokens.number()
    if count != int(count) or not 0 <= count <= 6:
        raise DataFormatError(f"{tokens.path}: line {line}: bad channel count {count:g} for joint {joint.name!r}")
    joint.channels = [tokens.next() for _ in range(int(count))]
    unknown = [c for c in joint.channels if c not in _CHANNELS]
    if unknown:
        raise DataFormatError(f"{tokens.path}: line {line}: unknown channel {unknown[0]!r} for joint {joint.name!r}")


def _end_site(tokens: _Tokens) -> None:
    tokens.next("Site")
    tokens.next("{")
    tokens.next("OFFSET")
    [tokens.number() for _ in range(3)]
    tokens.next("}")


def _parse_joints(tokens: _Tokens, root_name: str) -> list[Joint]:
    """The joint tree from the root's ``{``, parents first, with an explicit stack.

    Iterative, so a skeleton of any depth parses (no recursion limit).
    """
    joints: list[Joint] = []
    stack = [_open_joint(tokens, root_name, -1, joints)]
    while stack:
        joint = joints[stack[-1]]
        line = tokens.line()
        tok = tokens.next()
        if tok == "}":
            stack.pop()
        elif tok == "CHANNELS":
            _channels(tokens, joint, line)
        elif tok == "JOINT":
            stack.append(_open_joint(tokens, tokens.next(), stack[-1], joints))
        elif tok == "End":
            _end_site(tokens)
        else:
            raise DataFormatError(f"{tokens.path}: line {line}: unexpected {tok!r} in joint {joint.name!r}")
    return joints


def _parse_hierarchy(lines: list[str], path: Path) -> list[Joint]:
    """The joints (parents first) of the HIERARCHY lines, channel columns assigned."""
    tokens = _Tokens(lines, path)
    tokens.next("HIERARCHY")
    tokens.next("ROOT")
    joints = _parse_joints(tokens, tokens.next())
    if tokens.i != len(tokens.items):
        raise DataFormatError(f"{path}: line {tokens.line()}: unexpected {tokens.next()!r} after the root joint")
    seen: set[str] = set()
    for j in joints:
        if j.name in seen:
            raise DataFormatError(f"{path}: joint name {j.name!r} appears twice")
        seen.add(j.name)
    column = 0
    for joint in joints:
        joint.first_column, column = column, column + len(joint.channels)
    return joints


def _parse_header_value(line: str, key: str, path: Path, number: int) -> float:
    head, _, value = line.partition(":")
    if head.strip().lower() != key.lower():
        raise DataFormatError(f"{path}: line {number}: expected '{key}: ...', found {line.strip()!r}")
    try:
        return float(value)
    except ValueError:
        raise DataFormatError(f"{path}: line {number}: {key} value {value.strip()!r} is not a number") from None


@dataclass
class BVHHeader:
    """What precedes the motion table: the joints, frame count and frame time.

    Attributes
    ----------
    joints : list of Joint
    n_frames : int
    frame_time : float
        Seconds.
    first_motion_line : int
        1-based line number of the first frame line.
    """

    joints: list
    n_frames: int
    frame_time: float
    first_motion_line: int

    @property
    def n_columns(self) -> int:
        return sum(len(j.channels) for j in self.joints)


def _read_header(handle, path: Path) -> BVHHeader:
    """Read the hierarchy and the MOTION header lines from an open text file."""
    lines, number = [], 0
    while True:
        raw = handle.readline()
        if not raw:
            raise DataFormatError(f"{path}: no MOTION section (truncated or not a BVH file)")
        number += 1
        if raw.strip() == "MOTION":
            break
        lines.append(raw)
    joints = _parse_hierarchy(lines, path)
    header = [handle.readline() for _ in range(2)]
    if not header[1]:
        raise DataFormatError(f"{path}: line {number + 2}: MOTION header incomplete (truncated)")
    n_frames = _parse_header_value(header[0], "Frames", path, number + 1)
    frame_time = _parse_header_value(header[1], "Frame Time", path, number + 2)
    if n_frames != int(n_frames) or n_frames < 1:
        raise DataFormatError(f"{path}: line {number + 1}: Frames must be a positive integer, got {n_frames:g}")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise DataFormatError(f"{path}: line {number + 2}: Frame Time must be positive, got {frame_time:g}")
    return BVHHeader(joints, int(n_frames), frame_time, number + 3)


def read_header(path: str | Path) -> BVHHeader:
    """The joints, frame count and frame time of a BVH file (the motion table is not read)."""
    path = Path(path)
    with _open_text(path) as handle:
        return _read_header(handle, path)


def _open_text(path: Path):
    size = path.stat().st_size if path.is_file() else 0
    if size > MAX_BVH_BYTES:
        raise DataFormatError(f"{path}: the file is {size / 2**20:.0f} MiB; the BVH importer reads at most "
                              f"{MAX_BVH_BYTES / 2**20:.0f} MiB (the motion table is held in memory)",
                              hint="split the take into shorter files and import them one by one")
    try:
        return open(path, encoding="utf-8", errors="strict")
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot read as text ({exc})") from exc


def _bad_motion_line(handle, header: BVHHeader, path: Path) -> DataFormatError:
    """Re-read the motion lines one by one to name the first bad one (error path only)."""
    t, n = 0, header.first_motion_line - 1
    for line in handle:
        n += 1
        fields = line.split()
        if not fields:
            continue
        if len(fields) != header.n_columns:
            return DataFormatError(f"{path}: line {n} (frame {t}): {len(fields)} values, "
                                   f"the hierarchy has {header.n_columns} channels")
        try:
            numbers = [float(f) for f in fields]
        except ValueError:
            return DataFormatError(f"{path}: line {n} (frame {t}): non-numeric value")
        if not all(math.isfinite(x) for x in numbers):
            return DataFormatError(f"{path}: line {n} (frame {t}): NaN or infinite value")
        t += 1
        if t == header.n_frames:
            break
    return DataFormatError(f"{path}: line {n}: truncated: Frames says {header.n_frames}, "
                           f"the file has {t} frame lines")


def _parse_motion(handle, header: BVHHeader, path: Path) -> np.ndarray:
    """The motion values (T, C), parsed in C by ``numpy.loadtxt`` (no per-line Python objects)."""
    start = handle.tell()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # "empty input" is reported below
            values = np.loadtxt(handle, dtype=np.float64, max_rows=header.n_frames, ndmin=2,
                                comments=None)
    except (ValueError, UnicodeDecodeError):
        handle.seek(start)
        raise _bad_motion_line(handle, header, path) from None
    if values.shape[0] < header.n_frames or (values.size and values.shape[1] != header.n_columns):
        handle.seek(start)
        raise _bad_motion_line(handle, header, path)
    if not np.isfinite(values).all():
        handle.seek(start)
        raise _bad_motion_line(handle, header, path)
    return values


def _local_transforms(joint: Joint, values: np.ndarray, is_root: bool) -> tuple[np.ndarray, np.ndarray]:
    """Local translation (T, 3) and rotation (T, 3, 3) of one joint."""
    T = values.shape[0]
    trans = np.repeat(joint.offset[None], T, axis=0)
    has_position = any(c.endswith("position") for c in joint.channels)
    if has_position and not is_root:
        trans[:] = 0.0
    rot = np.repeat(np.eye(3)[None], T, axis=0)
    for k, channel in enumerate(joint.channels):
        column = values[:, joint.first_column + k]
        axis = "XYZ".index(channel[0])
        if channel.endswith("position"):
            trans[:, axis] += column
        else:
            rot = rot @ Rotation.from_euler("XYZ"[axis], column[:, None], degrees=True).as_matrix()
    return trans, rot


def forward_kinematics(joints: list[Joint], values: np.ndarray,
                       wanted: list[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World poses of some joints, in the file's axes and units.

    Only the wanted joints and their ancestors are computed, and a pose is
    dropped once no wanted joint below it needs it, so memory stays
    ``O(T x depth)`` whatever the skeleton's size.

    Parameters
    ----------
    joints : list of Joint, parents first
    values : ndarray of shape (T, C)
        Motion channel values.
    wanted : list of int, optional
        Joint indices to return (default: every joint).

    Returns
    -------
    pos : ndarray of shape (T, W, 3)
    rot : ndarray of shape (T, W, 3, 3)
        In the order of ``wanted``.
    """
    wanted = list(range(len(joints))) if wanted is None else list(wanted)
    needed: set[int] = set()
    for j in wanted:
        while j >= 0 and j not in needed:
            needed.add(j)
            j = joints[j].parent
    last_use = {}                                   # joint -> last needed child index
    for j in sorted(needed):
        if joints[j].parent >= 0:
            last_use[joints[j].parent] = j
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    out = {}
    for j in sorted(needed):
        joint = joints[j]
        trans, local = _local_transforms(joint, values, joint.parent < 0)
        if joint.parent >= 0:
            parent_pos, parent_rot = poses[joint.parent]
            trans, local = parent_pos + np.einsum("tij,tj->ti", parent_rot, trans), parent_rot @ local
            if last_use.get(joint.parent) == j:
                del poses[joint.parent]
        poses[j] = (trans, local)
        if j in wanted:
            out[j] = poses[j]
    return (np.stack([out[j][0] for j in wanted], axis=1),
            np.stack([out[j][1] for j in wanted], axis=1))


def _axes(up: str, path: Path) -> np.ndarray:
    if up == "y":
        return _Y_UP_TO_WORLD
    if up == "z":
        return np.eye(3)
    raise DataFormatError(f"{path}: BVH up axis must be 'y' or 'z', got {up!r}", hint="pass --bvh-up y or --bvh-up z")


def _fps_from_frame_time(frame_time: float) -> float:
    fps = 1.0 / frame_time
    nearest = round(fps)
    return float(nearest) if nearest > 0 and abs(fps - nearest) < 1e-4 * fps else fps


def load_bvh(path: str | Path, segment_map: dict[str, str], units: str = "m", up: str = "y") -> MocapData:
    """Import a BVH file as a container (one sequence).

    Parameters
    ----------
    path : str or Path
    segment_map : dict
        Segment -> joint name.
    units : str
        ``m``, ``cm``, ``mm`` or ``in``.
    up : str
        ``y`` or ``z``.

    Returns
    -------
    MocapData
    """
    path = Path(path)
    if units not in UNITS_TO_MM:
        raise DataFormatError(f"{path}: unknown BVH units {units!r}; use one of {', '.join(UNITS_TO_MM)}",
                              hint="pass --bvh-units m|cm|mm|in")
    axes = _axes(up, path)
    try:
        with _open_text(path) as handle:
            header = _read_header(handle, path)
            idx = _segment_joints(header.joints, segment_map, path)
            values = _parse_motion(handle, header, path)
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{path}: cannot read as text ({exc})") from exc
    with np.errstate(over="ignore", invalid="ignore"):  # absurd values are reported by from_world_poses
        pos, rot = forward_kinematics(header.joints, values, idx)
        del values                                      # the motion table is no longer needed
        seg_pos = np.einsum("ij,tkj->tki", axes, pos) * UNITS_TO_MM[units]
        seg_rot = axes @ rot @ axes.T
    del pos, rot
    valid = np.ones((seg_pos.shape[0], N_SEGMENTS), bool)
    return from_world_poses(seg_pos, seg_rot, valid, _fps_from_frame_time(header.frame_time),
                            np.zeros(1, np.int64), str(path))


def _segment_joints(joints: list[Joint], segment_map: dict[str, str], path: Path) -> list[int]:
    """Joint index of each segment; an unknown name is named with the file's joints listed."""
    index = {j.name: i for i, j in enumerate(joints)}
    unknown = [f"{s}={segment_map[s]}" for s in SEGMENTS if segment_map[s] not in index]
    if unknown:
        raise unknown_names_error(path, "joint", unknown, list(index), "--segments")
    return [index[segment_map[s]] for s in SEGMENTS]


def write_bvh(path: str | Path, pos_mm: np.ndarray, rot: np.ndarray, fps: float,
              rotation_order: str = "YXZ", units: str = "m") -> None:
    """Write segment poses as a BVH file (y up, the body the root, the others its children).

    Parameters
    ----------
    path : str or Path
    pos_mm : ndarray of shape (T, 4, 3)
        World positions, vpigeon axes, mm.
    rot : ndarray of shape (T, 4, 3, 3)
    fps : float
    rotation_order : str
        Order of the rotation channels, a permutation of ``XYZ``.
    units : str
        Length unit written (``m`` keeps 1e-3 mm with 6 decimals).
    """
    scale = 1.0 / UNITS_TO_MM[units]
    A = _Y_UP_TO_WORLD
    p = np.einsum("ji,tkj->tki", A, pos_mm) * scale  # A^T p
    R = A.T @ rot @ A
    local_p = np.einsum("tji,tkj->tki", R[:, 0], p[:, 1:] - p[:, :1])  # (T, 3, 3)
    local_R = np.swapaxes(R[:, :1], -1, -2) @ R[:, 1:]
    euler = [Rotation.from_matrix(R[:, 0]).as_euler(rotation_order, degrees=True)]
    euler += [Rotation.from_matrix(local_R[:, k]).as_euler(rotation_order, degrees=True) for k in range(3)]
    columns = [p[:, 0], euler[0]] + [c for k in range(3) for c in (local_p[:, k], euler[k + 1])]
    channels = "Xposition Yposition Zposition " + " ".join(f"{a}rotation" for a in rotation_order)
    lines = ["HIERARCHY", f"ROOT {SEGMENTS[0]}", "{", "\tOFFSET 0.000000 0.000000 0.000000", f"\tCHANNELS 6 {channels}"]
    for k, name in enumerate(SEGMENTS[1:]):
        offset = " ".join(f"{v:.6f}" for v in local_p[:, k].mean(axis=0))
        lines += [f"\tJOINT {name}", "\t{", f"\t\tOFFSET {offset}", f"\t\tCHANNELS 6 {channels}",
                  "\t\tEnd Site", "\t\t{", "\t\t\tOFFSET 0.000000 0.000000 0.000000", "\t\t}", "\t}"]
    lines += ["}", "MOTION", f"Frames: {pos_mm.shape[0]}", f"Frame Time: {1.0 / fps:.10f}"]
    table = np.concatenate(columns, axis=1)
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in table)
    Path(path).write_text("\n".join(lines) + "\n" + body + "\n", encoding="utf-8")
