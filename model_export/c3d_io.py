"""C3D marker files <-> segment poses, through the ``c3d`` PyPI package.

Marker map: ``body=B1+B2+B3[+...],head=...,left_foot=...,right_foot=...``,
at least three markers per segment, listed in this order of meaning:

* the first marker is the segment origin;
* the second lies on the segment's +x axis (forward: beak, toes);
* the third lies in the segment's x-y plane on the +y (left) side;
* further markers may be anywhere on the segment.

The segment's marker layout (each marker's coordinates in that frame) is the
average, over the frames where the first three markers are seen, of the
frame those three define. Every frame's pose is then the least-squares
rigid fit (Kabsch, by SVD) of the layout to the markers seen in that frame;
a segment with fewer than three seen markers is missing in that frame
(mask False). Invalid points (negative residual) are occluded; a NaN
coordinate on a point the file marks valid is an error.

Sequence boundaries travel in an optional parameter ``VPIGEON:SEQ_STARTS``
(written by ``vpigeon synth``); without it a file is one sequence.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import c3d
import numpy as np

from controller.kinematics import N_SEGMENTS, SEGMENTS
from model_export.container import MocapData
from model_export.io import from_world_poses
from vpigeon.errors import DataFormatError

_UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
#: seen markers whose second singular value is below this fraction of the first are collinear
_MIN_SPREAD_RATIO = 1e-8


def frame_from_three(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray) -> np.ndarray:
    """Rotation of the frame with origin p1, +x toward p2, p3 in the +y half-plane.

    Parameters
    ----------
    p1, p2, p3 : ndarray of shape (T, 3)

    Returns
    -------
    ndarray of shape (T, 3, 3)
        Columns are the frame's x, y, z axes in world coordinates.
    """
    x = p2 - p1
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.cross(x, p3 - p1)
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def marker_layout(markers: np.ndarray, valid: np.ndarray, where: str) -> np.ndarray:
    """Average marker coordinates in the frame the first three markers define.

    Parameters
    ----------
    markers : ndarray of shape (T, M, 3)
        One segment's markers, mm, M >= 3.
    valid : ndarray of shape (T, M), bool
    where : str
        Named in errors.

    Returns
    -------
    ndarray of shape (M, 3)
        Layout in segment coordinates, mm.
    """
    usable = valid[:, :3].all(axis=1)
    if not usable.any():
        raise DataFormatError(f"{where}: its first three markers are never seen together",
                              hint="list three markers that are seen together first in the marker map")
    m = markers[usable].astype(float)
    R = frame_from_three(m[:, 0], m[:, 1], m[:, 2])
    local = np.einsum("tji,tmj->tmi", R, m - m[:, :1])  # R^T (m - origin)
    seen = valid[usable][:, :, None]
    count = seen.sum(axis=0)
    if np.any(count[:, 0] == 0):
        absent = int(np.flatnonzero(count[:, 0] == 0)[0])
        raise DataFormatError(f"{where}: marker {absent + 1} of the map is never seen with the first three")
    return np.where(seen, local, 0.0).sum(axis=0) / count


def rigid_fit(layout: np.ndarray, markers: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame least-squares rigid fit (Kabsch) of a marker layout.

    Parameters
    ----------
    layout : ndarray of shape (M, 3)
        Marker coordinates in segment coordinates, mm.
    markers : ndarray of shape (T, M, 3)
        Observed world marker positions, mm.
    valid : ndarray of shape (T, M), bool

    Returns
    -------
    pos_mm : ndarray of shape (T, 3)
        Segment origin in world coordinates.
    rot : ndarray of shape (T, 3, 3)
        Segment rotation (identity where not fitted).
    fitted : ndarray of shape (T,), bool
        False where fewer than 3 markers are seen or they are collinear.
    """
    w = valid.astype(float)[:, :, None]  # (T, M, 1)
    n = np.maximum(w.sum(axis=1), 1.0)  # (T, 1)
    obs = np.where(valid[:, :, None], markers, 0.0)
    c_obs = (w * obs).sum(axis=1) / n
    c_ref = (w * layout[None]).sum(axis=1) / n
    H = np.einsum("tmi,tmj->tij", w * (layout[None] - c_ref[:, None]), obs - c_obs[:, None])
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    D = np.zeros_like(H)
    D[:, 0, 0], D[:, 1, 1], D[:, 2, 2] = 1.0, 1.0, np.where(d == 0, 1.0, d)
    rot = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)
    fitted = (valid.sum(axis=1) >= 3) & (S[:, 1] > _MIN_SPREAD_RATIO * S[:, 0])
    rot[~fitted] = np.eye(3)
    pos = c_obs - np.einsum("tij,tj->ti", rot, c_ref)
    return pos, rot, fitted


def fit_segments(markers: np.ndarray, valid: np.ndarray, groups: list[list[int]],
                 where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment poses from markers, one marker group per segment.

    Parameters
    ----------
    markers : ndarray of shape (T, M, 3), mm
    valid : ndarray of shape (T, M), bool
    groups : list of 4 lists of int
        Marker indices of body, head, left_foot, right_foot (map order).
    where : str

    Returns
    -------
    pos_mm (T, 4, 3), rot (T, 4, 3, 3), seg_valid (T, 4) bool
    """
    T = markers.shape[0]
    pos, rot = np.zeros((T, N_SEGMENTS, 3)), np.zeros((T, N_SEGMENTS, 3, 3))
    seg_valid = np.zeros((T, N_SEGMENTS), bool)
    for k, idx in enumerate(groups):
        layout = marker_layout(markers[:, idx], valid[:, idx], f"{where}: segment {SEGMENTS[k]!r}")
        pos[:, k], rot[:, k], seg_valid[:, k] = rigid_fit(layout, markers[:, idx], valid[:, idx])
    return pos, rot, seg_valid


def _marker_groups(marker_map: dict[str, str], labels: list[str], path: Path) -> list[list[int]]:
    index = {label: i for i, label in enumerate(labels)}
    groups = []
    for segment in SEGMENTS:
        names = [n.strip() for n in marker_map[segment].split("+") if n.strip()]
        if len(names) < 3:
            raise DataFormatError(f"{path}: segment {segment!r} has {len(names)} marker(s) in the map; it needs at least 3",
                                  hint="write e.g. body=B1,B2,B3;... (origin, +x, +y side)")
        unknown = [n for n in names if n not in index]
        if unknown:
            raise DataFormatError(f"{path}: unknown marker(s) {unknown} for segment {segment!r}; "
                                  f"the file has {', '.join(labels)}",
                                  hint=f"fix --markers with labels the file has (`vpigeon info {path}` "
                                       "lists them)")
        groups.append([index[n] for n in names])
    return groups


@dataclass
class _C3DContents:
    """What the importer needs from a C3D file, read in one guarded pass."""

    labels: list
    points: np.ndarray  # (T, M, 5) float64; residual (col 3) < 0 where invalid
    rate: float
    unit: str
    seq_starts: np.ndarray | None
    promised_frames: int
    hit_eof: bool


def _read_contents(handle) -> _C3DContents:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reader = c3d.Reader(handle)
        labels = [str(s).strip() for s in reader.point_labels]
        frames = [p for _, p, _ in reader.read_frames(copy=True, check_nan=False)]
        points = np.array(frames, dtype=np.float64).reshape(len(frames), reader.point_used, 5)
    unit = reader.get("POINT:UNITS")
    starts = reader.get("VPIGEON:SEQ_STARTS")
    return _C3DContents(
        labels=labels, points=points,
        rate=float(reader.point_rate), unit=unit.string_value.strip().lower() if unit is not None else "mm",
        seq_starts=None if starts is None else np.atleast_1d(starts.float_array).astype(np.float64),
        promised_frames=int(reader.frame_count), hit_eof=any("end of file" in str(w.message) for w in caught))


def _read_c3d(path: Path) -> _C3DContents:
    """Read a C3D file; any failure inside the ``c3d`` package becomes a DataFormatError."""
    try:
        with open(path, "rb") as handle:
            contents = _read_contents(handle)
    except FileNotFoundError as exc:
        raise DataFormatError(f"{path}: no such file", hint="check the path") from exc
    except Exception as exc:  # noqa: BLE001 - the c3d package raises many types on corrupt input
        raise DataFormatError(f"{path}: not a readable C3D file ({type(exc).__name__}: {exc})") from exc
    T, M = contents.points.shape[:2]
    if contents.hit_eof or T < contents.promised_frames:
        raise DataFormatError(f"{path}: truncated: the header promises {contents.promised_frames} frames, "
                              f"the data stops at frame {T}")
    if T == 0:
        raise DataFormatError(f"{path}: no frames")
    if len(contents.labels) < M:
        raise DataFormatError(f"{path}: POINT:LABELS has {len(contents.labels)} names for {M} points")
    if contents.unit not in _UNITS_TO_MM:
        raise DataFormatError(f"{path}: POINT:UNITS is {contents.unit!r}; supported: {', '.join(_UNITS_TO_MM)}")
    if not (np.isfinite(contents.rate) and contents.rate > 0):
        raise DataFormatError(f"{path}: POINT:RATE {contents.rate!r} is not a positive frame rate")
    return contents


def read_summary(path: str | Path) -> tuple[list, int, float, str]:
    """Marker labels, frame count, frame rate and units of a C3D file (the frames are not read)."""
    path = Path(path)
    try:
        with open(path, "rb") as handle, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reader = c3d.Reader(handle)
            labels = [str(s).strip() for s in reader.point_labels][:reader.point_used]
            unit = reader.get("POINT:UNITS")
            return (labels, int(reader.frame_count), float(reader.point_rate),
                    unit.string_value.strip() if unit is not None else "mm")
    except Exception as exc:  # noqa: BLE001 - the c3d package raises many types on corrupt input
        raise DataFormatError(f"{path}: not a readable C3D file ({type(exc).__name__}: {exc})") from exc


def _sequence_starts(raw: np.ndarray | None, n_frames: int, path: Path) -> np.ndarray:
    if raw is None:
        return np.zeros(1, np.int64)
    starts = np.rint(np.nan_to_num(raw, nan=-1.0)).astype(np.int64)
    if starts.size == 0 or starts[0] != 0 or np.any(np.diff(starts) <= 0) or starts[-1] >= n_frames:
        raise DataFormatError(f"{path}: VPIGEON:SEQ_STARTS {starts[:8]} does not fit {n_frames} frames")
    return starts


def load_c3d(path: str | Path, marker_map: dict[str, str]) -> MocapData:
    """Import a C3D file as a container.

    Parameters
    ----------
    path : str or Path
    marker_map : dict
        Segment -> ``+``-joined marker labels (see the module docstring).

    Returns
    -------
    MocapData
    """
    path = Path(path)
    contents = _read_c3d(path)
    labels, points = contents.labels, contents.points
    groups = _marker_groups(marker_map, labels, path)
    valid = points[:, :, 3] >= 0
    bad = valid & ~np.isfinite(points[:, :, :3]).all(axis=2)
    if bad.any():
        t, m = np.argwhere(bad)[0]
        raise DataFormatError(f"{path}: frame {t}: marker {labels[m]!r} has NaN/inf coordinates but is marked valid")
    markers = np.where(valid[:, :, None], points[:, :, :3], 0.0) * _UNITS_TO_MM[contents.unit]
    if np.abs(markers).max() > 1e9:
        t, m = np.unravel_index(np.argmax(np.abs(markers).max(axis=2)), markers.shape[:2])
        raise DataFormatError(f"{path}: frame {t}: marker {labels[m]!r} is more than 1000 km away (corrupt file?)")
    pos, rot, seg_valid = fit_segments(markers, valid, groups, str(path))
    return from_world_poses(pos, rot, seg_valid, contents.rate,
                            _sequence_starts(contents.seq_starts, points.shape[0], path), str(path))


def write_c3d(path: str | Path, markers_mm: np.ndarray, valid: np.ndarray, labels: list[str],
              fps: float, sequence_starts: np.ndarray) -> None:
    """Write markers to a float C3D file (mm), invalid points flagged.

    Parameters
    ----------
    path : str or Path
    markers_mm : ndarray of shape (T, M, 3)
    valid : ndarray of shape (T, M), bool
    labels : list of M str
    fps : float
    sequence_starts : ndarray of shape (S,)
        Stored as ``VPIGEON:SEQ_STARTS`` (float, exact below 2**24).
    """
    T, M, _ = markers_mm.shape
    points = np.zeros((T, M, 5), np.float32)
    points[:, :, :3] = markers_mm
    points[:, :, 3] = np.where(valid, 0.0, -1.0)
    points[:, :, 4] = np.where(valid, 1.0, 0.0)
    writer = c3d.Writer(point_rate=float(fps), point_units="mm  ")
    empty = np.zeros((0, 0), np.float32)
    writer.add_frames([(points[t], empty) for t in range(T)])
    writer.set_point_labels(labels)
    group = writer.add_group(writer.numeric_key_next, "VPIGEON", "vpigeon metadata")
    group.add_array("SEQ_STARTS", "first frame of each sequence", np.asarray(sequence_starts, np.float32))
    with open(path, "wb") as handle, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        writer.write(handle)
