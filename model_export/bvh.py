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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from controller.kinematics import N_SEGMENTS, SEGMENTS
from model_export.container import MocapData
from model_export.io import from_world_poses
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


def _parse_joint(tokens: _Tokens, name: str, parent: int, joints: list[Joint]) -> None:
    tokens.next("{")
    tokens.next("OFFSET")
    joint = Joint(name, parent, np.array([tokens.number() for _ in range(3)]))
    index = len(joints)
    joints.append(joint)
    while True:
        line = tokens.line()
        tok = tokens.next()
        if tok == "}":
            return
        if tok == "CHANNELS":
            count = tokens.number()
            if count != int(count) or not 0 <= count <= 6:
                raise DataFormatError(f"{tokens.path}: line {line}: bad channel count {count:g} for joint {name!r}")
            joint.channels = [tokens.next() for _ in range(int(count))]
            unknown = [c for c in joint.channels if c not in _CHANNELS]
            if unknown:
                raise DataFormatError(f"{tokens.path}: line {line}: unknown channel {unknown[0]!r} for joint {name!r}")
        elif tok == "JOINT":
            _parse_joint(tokens, tokens.next(), index, joints)
        elif tok == "End":
            tokens.next("Site")
            tokens.next("{")
            tokens.next("OFFSET")
            [tokens.number() for _ in range(3)]
            tokens.next("}")
        else:
            raise DataFormatError(f"{tokens.path}: line {line}: unexpected {tok!r} in joint {name!r}")


def _parse_hierarchy(lines: list[str], path: Path) -> tuple[list[Joint], int]:
    """Return the joints (parents first) and the index of the MOTION line."""
    try:
        motion_at = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")
    except StopIteration:
        raise DataFormatError(f"{path}: no MOTION section (truncated or not a BVH file)") from None
    tokens = _Tokens(lines[:motion_at], path)
    tokens.next("HIERARCHY")
    tokens.next("ROOT")
    joints: list[Joint] = []
    _parse_joint(tokens, tokens.next(), -1, joints)
    if tokens.i != len(tokens.items):
        raise DataFormatError(f"{path}: line {tokens.line()}: unexpected {tokens.next()!r} after the root joint")
    names = [j.name for j in joints]
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate:
        raise DataFormatError(f"{path}: joint name {duplicate!r} appears twice")
    column = 0
    for joint in joints:
        joint.first_column, column = column, column + len(joint.channels)
    return joints, motion_at


def _parse_header_value(line: str, key: str, path: Path, number: int) -> float:
    head, _, value = line.partition(":")
    if head.strip().lower() != key.lower():
        raise DataFormatError(f"{path}: line {number}: expected '{key}: ...', found {line.strip()!r}")
    try:
        return float(value)
    except ValueError:
        raise DataFormatError(f"{path}: line {number}: {key} value {value.strip()!r} is not a number") from None


def _parse_motion(lines: list[str], motion_at: int, n_columns: int, path: Path) -> tuple[np.ndarray, float]:
    """Return motion values (T, C) and the frame time (s)."""
    if len(lines) < motion_at + 3:
        raise DataFormatError(f"{path}: line {len(lines)}: MOTION header incomplete (truncated)")
    n_frames = _parse_header_value(lines[motion_at + 1], "Frames", path, motion_at + 2)
    frame_time = _parse_header_value(lines[motion_at + 2], "Frame Time", path, motion_at + 3)
    if n_frames != int(n_frames) or n_frames < 1:
        raise DataFormatError(f"{path}: line {motion_at + 2}: Frames must be a positive integer, got {n_frames:g}")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise DataFormatError(f"{path}: line {motion_at + 3}: Frame Time must be positive, got {frame_time:g}")
    body = [(n, line) for n, line in enumerate(lines[motion_at + 3:], start=motion_at + 4) if line.strip()]
    if len(body) < n_frames:
        raise DataFormatError(f"{path}: line {len(lines)}: truncated: Frames says {int(n_frames)}, "
                              f"the file has {len(body)} frame lines")
    values = np.empty((int(n_frames), n_columns))
    for t, (number, line) in enumerate(body[:int(n_frames)]):
        fields = line.split()
        if len(fields) != n_columns:
            raise DataFormatError(f"{path}: line {number} (frame {t}): {len(fields)} values, "
                                  f"the hierarchy has {n_columns} channels")
        try:
            values[t] = [float(f) for f in fields]
        except ValueError:
            raise DataFormatError(f"{path}: line {number} (frame {t}): non-numeric value") from None
        if not np.isfinite(values[t]).all():
            raise DataFormatError(f"{path}: line {number} (frame {t}): NaN or infinite value")
    return values, frame_time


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


def forward_kinematics(joints: list[Joint], values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses of every joint, in the file's axes and units.

    Parameters
    ----------
    joints : list of Joint, parents first
    values : ndarray of shape (T, C)
        Motion channel values.

    Returns
    -------
    pos : ndarray of shape (T, J, 3)
    rot : ndarray of shape (T, J, 3, 3)
    """
    T, J = values.shape[0], len(joints)
    pos, rot = np.zeros((T, J, 3)), np.zeros((T, J, 3, 3))
    for j, joint in enumerate(joints):
        trans, local = _local_transforms(joint, values, joint.parent < 0)
        if joint.parent < 0:
            pos[:, j], rot[:, j] = trans, local
        else:
            parent_rot = rot[:, joint.parent]
            pos[:, j] = pos[:, joint.parent] + np.einsum("tij,tj->ti", parent_rot, trans)
            rot[:, j] = parent_rot @ local
    return pos, rot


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
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFormatError(f"{path}: cannot read as text ({exc})") from exc
    joints, motion_at = _parse_hierarchy(lines, path)
    names = [j.name for j in joints]
    unknown = [f"{s}={segment_map[s]}" for s in SEGMENTS if segment_map[s] not in names]
    if unknown:
        raise DataFormatError(f"{path}: unknown joint(s) {', '.join(unknown)}; the file has {', '.join(names)}")
    values, frame_time = _parse_motion(lines, motion_at, sum(len(j.channels) for j in joints), path)
    idx = [names.index(segment_map[s]) for s in SEGMENTS]
    with np.errstate(over="ignore", invalid="ignore"):  # absurd values are reported by from_world_poses
        pos, rot = forward_kinematics(joints, values)
        seg_pos = np.einsum("ij,tkj->tki", axes, pos[:, idx]) * UNITS_TO_MM[units]
        seg_rot = axes @ rot[:, idx] @ axes.T
    valid = np.ones((values.shape[0], N_SEGMENTS), bool)
    return from_world_poses(seg_pos, seg_rot, valid, _fps_from_frame_time(frame_time), np.zeros(1, np.int64), str(path))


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
