"""Resampling and gap filling of segment poses.

Translations are interpolated linearly and rotations by spherical linear
interpolation (``scipy.spatial.transform.Slerp``), always per sequence and
in world coordinates, then converted back to the representation, so the
body-centred dims stay consistent with the integrated trajectory.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from controller.kinematics import N_SEGMENTS, SEGMENTS, representation_to_world, world_to_representation
from model_export.container import MocapData
from vpigeon.errors import DataFormatError


def interpolate_poses(t_src: np.ndarray, pos_mm: np.ndarray, rot: np.ndarray,
                      t_dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate one segment's poses at new times (held constant outside).

    Parameters
    ----------
    t_src : ndarray of shape (n,)
        Increasing source times (any unit).
    pos_mm : ndarray of shape (n, 3)
    rot : ndarray of shape (n, 3, 3)
    t_dst : ndarray of shape (m,)

    Returns
    -------
    pos_mm : ndarray of shape (m, 3)
        Linear interpolation.
    rot : ndarray of shape (m, 3, 3)
        Slerp between the bracketing rotations.
    """
    out_pos = np.stack([np.interp(t_dst, t_src, pos_mm[:, i]) for i in range(3)], axis=1)
    if t_src.shape[0] == 1:
        return out_pos, np.repeat(rot[:1], t_dst.shape[0], axis=0)
    clipped = np.clip(t_dst, t_src[0], t_src[-1])
    out_rot = Slerp(t_src, Rotation.from_matrix(rot))(clipped).as_matrix()
    return out_pos, out_rot


def fill_gaps(pos_mm: np.ndarray, rot: np.ndarray, valid: np.ndarray, where: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Fill unobserved segment poses of one sequence by interpolation.

    Parameters
    ----------
    pos_mm : ndarray of shape (T, 4, 3)
    rot : ndarray of shape (T, 4, 3, 3)
    valid : ndarray of shape (T, 4), bool
        True where the segment pose was observed.
    where : str
        Named in the error message (file and sequence).

    Returns
    -------
    pos_mm, rot : filled copies; observed frames are unchanged, gaps are
        interpolated between the observed frames around them, and the ends
        hold the nearest observed pose.

    Raises
    ------
    DataFormatError
        If a segment is never observed in the sequence.
    """
    pos_mm, rot = pos_mm.copy(), rot.copy()
    frames = np.arange(pos_mm.shape[0], dtype=float)
    for k in range(N_SEGMENTS):
        seen = np.flatnonzero(valid[:, k])
        if seen.size == 0:
            raise DataFormatError(f"{where}: segment {SEGMENTS[k]!r} is never observed",
                                  hint="check the segment/marker map, or cut the sequence where it is tracked")
        if seen.size == valid.shape[0]:
            continue
        gaps = np.flatnonzero(~valid[:, k])
        p, r = interpolate_poses(frames[seen], pos_mm[seen, k], rot[seen, k], frames[gaps])
        pos_mm[gaps, k], rot[gaps, k] = p, r
    return pos_mm, rot


def _world_of_sequence(data: MocapData, start: int, stop: int, index: int) -> tuple[np.ndarray, np.ndarray]:
    if data.world_pos_mm is not None:
        return data.world_pos_mm[start:stop], data.world_rot[start:stop]
    return representation_to_world(data.frames[start:stop], data.start_pose(index))


def _resample_mask(mask: np.ndarray, src_index: np.ndarray) -> np.ndarray:
    """A new frame's dim is observed when both bracketing source frames are.

    ``src_index`` (m,) is each new frame's fractional source frame index.
    """
    last = mask.shape[0] - 1
    lo = np.clip(np.floor(src_index + 1e-6).astype(int), 0, last)
    hi = np.clip(np.ceil(src_index - 1e-6).astype(int), 0, last)
    return mask[lo] & mask[hi]


def _resample_sequence(data: MocapData, index: int, start: int, stop: int, fps: float) -> dict:
    pos, rot = _world_of_sequence(data, start, stop, index)
    n_src = stop - start
    t_src = np.arange(n_src) / data.fps
    n_dst = int(np.floor((n_src - 1) * fps / data.fps + 1e-9)) + 1
    t_dst = np.arange(n_dst) / fps
    new_pos = np.empty((n_dst, N_SEGMENTS, 3))
    new_rot = np.empty((n_dst, N_SEGMENTS, 3, 3))
    for k in range(N_SEGMENTS):
        new_pos[:, k], new_rot[:, k] = interpolate_poses(t_src, pos[:, k], rot[:, k], t_dst)
    frames, start_pose = world_to_representation(new_pos, new_rot)
    part = {"frames": frames, "mask": _resample_mask(data.mask[start:stop], t_dst * data.fps),
            "start": start_pose.as_array(), "pos": new_pos, "rot": new_rot, "phase": None}
    if data.phase is not None:
        nearest = np.clip(np.rint(t_dst * data.fps).astype(int), 0, n_src - 1)
        part["phase"] = data.phase[start:stop][nearest]
    return part


def resample(data: MocapData, fps: float) -> MocapData:
    """Resample every sequence of ``data`` to ``fps`` frames per second.

    Each sequence keeps its first frame's time (0) and ends at or before its
    last frame's time. ``phase`` takes the nearest source frame's label.

    Parameters
    ----------
    data : MocapData
    fps : float
        Target frame rate, > 0.

    Returns
    -------
    MocapData
        With world poses, and ``source`` naming the resampling.
    """
    if not (np.isfinite(fps) and fps > 0):
        raise DataFormatError(f"{data.source}: target fps must be positive, got {fps!r}",
                              hint="pass --fps with a positive number")
    if fps == data.fps:
        return data
    parts = [_resample_sequence(data, i, a, b, fps) for i, (a, b) in enumerate(data.sequence_bounds())]
    lengths = [p["frames"].shape[0] for p in parts]
    phase = None if data.phase is None else np.concatenate([p["phase"] for p in parts]).astype(np.int8)
    return MocapData(
        frames=np.concatenate([p["frames"] for p in parts]),
        mask=np.concatenate([p["mask"] for p in parts]),
        fps=float(fps),
        sequence_starts=np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64),
        start_poses=np.stack([p["start"] for p in parts]),
        source=f"{data.source} resampled to {fps:g} fps",
        world_pos_mm=np.concatenate([p["pos"] for p in parts]),
        world_rot=np.concatenate([p["rot"] for p in parts]),
        phase=phase,
    )

