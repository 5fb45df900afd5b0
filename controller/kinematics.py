"""Pose kinematics shared by the offline tools and the rig: the one copy.

World frame: right-handed, z up, millimetres. A segment pose is a position
``(3,)`` mm and a rotation matrix ``(3, 3)`` mapping segment to world
coordinates. Segments are always ordered ``SEGMENTS``.

The 24-dof representation (see docs/ARCHITECTURE.md) stores, per frame, the
body's ground-plane displacement in the previous frame's heading frame, its
height, its heading change and its tilt, then the head and feet relative to
the body frame (translation in mm, rotation as an exponential map in rad).

Rotation matrices are converted to exponential maps through
``scipy.spatial.transform.Rotation`` (a well-kept, quaternion-based
implementation that is stable near 0 and pi); the forward exponential map is
written here so that the rig's per-frame integrator can evaluate it without
allocating.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

SEGMENTS = ("body", "head", "left_foot", "right_foot")
N_SEGMENTS = 4
N_DOF = 24

#: below this angle (rad) the Rodrigues coefficients use their Taylor series
_SMALL_ANGLE_RAD = 1e-4


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-pi, pi].

    Parameters
    ----------
    angle_rad : float or ndarray of any shape
        Angles in radians.

    Returns
    -------
    float or ndarray, same shape
    """
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle_rad, dtype=float), 2 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def _rodrigues_coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return a = sin(t)/t and b = (1 - cos t)/t**2, with series near 0.

    Parameters
    ----------
    theta : ndarray of shape (...)
        Rotation angles in radians (non-negative).

    Returns
    -------
    a, b : ndarray of shape (...)
    """
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - np.cos(safe)) / (safe * safe))
    return a, b


def skew(r: np.ndarray) -> np.ndarray:
    """Cross-product matrices.

    Parameters
    ----------
    r : ndarray of shape (..., 3)

    Returns
    -------
    K : ndarray of shape (..., 3, 3)
        ``K @ v == cross(r, v)``.
    """
    r = np.asarray(r, dtype=float)
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -r[..., 2], r[..., 1]
    K[..., 1, 0], K[..., 1, 2] = r[..., 2], -r[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -r[..., 1], r[..., 0]
    return K


def expmap_to_rotmat(r: np.ndarray) -> np.ndarray:
    """Rotation matrices from exponential maps (Rodrigues' formula).

    Parameters
    ----------
    r : ndarray of shape (..., 3)
        Axis times angle, rad. Any norm is accepted.

    Returns
    -------
    R : ndarray of shape (..., 3, 3)
        Proper rotation matrices; finite and smooth at and near r = 0.
    """
    r = np.asarray(r, dtype=float)
    theta = np.linalg.norm(r, axis=-1)
    a, b = _rodrigues_coefficients(theta)
    K = skew(r)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def rotmat_to_expmap(R: np.ndarray) -> np.ndarray:
    """Exponential maps of rotation matrices, with norm in [0, pi].

    Parameters
    ----------
    R : ndarray of shape (..., 3, 3)
        Rotation matrices (small deviations from orthonormality are
        projected away).

    Returns
    -------
    r : ndarray of shape (..., 3)
        Axis times angle, rad, ``|r| <= pi``.
    """
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(R.shape[:-2] + (3,))
    r = Rotation.from_matrix(flat).as_rotvec()
    return r.reshape(R.shape[:-2] + (3,))


def unwrap_expmaps(r: np.ndarray) -> np.ndarray:
    """Make a sequence of exponential maps continuous across frames.

    Each frame's map is replaced by the equivalent map ``r + 2 pi k r/|r|``
    (the same rotation) closest to the previous frame's result, which removes
    the jump where a rotation crosses an angle of pi.

    Parameters
    ----------
    r : ndarray of shape (T, 3)
        Exponential maps, rad.

    Returns
    -------
    ndarray of shape (T, 3)
        The same rotations; norms may exceed pi.
    """
    r = np.array(r, dtype=float)
    theta = np.linalg.norm(r, axis=1)
    for t in range(1, r.shape[0]):
        if theta[t] < _SMALL_ANGLE_RAD:
            continue
        axis = r[t] / theta[t]
        k = np.round((r[t - 1] @ axis - theta[t]) / (2 * np.pi))
        r[t] = (theta[t] + 2 * np.pi * k) * axis
    return r


def rotz(angle_rad: np.ndarray) -> np.ndarray:
    """Rotations about world z.

    Parameters
    ----------
    angle_rad : ndarray of shape (...)

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    R = np.zeros(np.shape(angle_rad) + (3, 3))
    R[..., 0, 0], R[..., 0, 1] = c, -s
    R[..., 1, 0], R[..., 1, 1] = s, c
    R[..., 2, 2] = 1.0
    return R


def heading_and_tilt(R_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split body rotations into heading and tilt: ``R = Rz(heading) @ S``.

    S is the rotation about a horizontal axis (swing-twist decomposition
    about world z). Undefined only for a body turned upside down.

    Parameters
    ----------
    R_body : ndarray of shape (T, 3, 3)

    Returns
    -------
    heading_rad : ndarray of shape (T,)
        In (-pi, pi].
    tilt : ndarray of shape (T, 2)
        x, y components of the exponential map of S, rad.
    """
    quat = Rotation.from_matrix(R_body.reshape(-1, 3, 3)).as_quat()  # (x, y, z, w)
    heading = wrap_angle(2.0 * np.arctan2(quat[:, 2], quat[:, 3]))
    tilt_rot = np.swapaxes(rotz(heading), -1, -2) @ R_body.reshape(-1, 3, 3)
    tilt = rotmat_to_expmap(tilt_rot)[:, :2]
    return heading.reshape(R_body.shape[:-2]), tilt.reshape(R_body.shape[:-2] + (2,))


@dataclass(frozen=True)
class StartPose:
    """Where a sequence starts on the ground plane.

    Attributes
    ----------
    xy_mm : ndarray of shape (2,)
        Body position on the ground plane at frame 0, mm.
    heading_rad : float
        Body heading at frame 0, rad.
    """

    xy_mm: np.ndarray
    heading_rad: float

    def as_array(self) -> np.ndarray:
        """Return ``(3,)`` float64: x_mm, y_mm, heading_rad (the container row)."""
        return np.array([self.xy_mm[0], self.xy_mm[1], self.heading_rad], dtype=float)

    @classmethod
    def from_array(cls, row: np.ndarray) -> "StartPose":
        """Build from a ``(3,)`` container row (x_mm, y_mm, heading_rad)."""
        row = np.asarray(row, dtype=float)
        return cls(xy_mm=row[:2].copy(), heading_rad=float(row[2]))


def _check_world_shapes(pos_mm: np.ndarray, rot: np.ndarray) -> None:
    if pos_mm.ndim != 3 or pos_mm.shape[1:] != (N_SEGMENTS, 3):
        raise ValueError(f"pos_mm must have shape (T, 4, 3), got {pos_mm.shape}")
    if rot.shape != pos_mm.shape[:2] + (3, 3):
        raise ValueError(f"rot must have shape (T, 4, 3, 3), got {rot.shape}")


def world_to_representation(pos_mm: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, StartPose]:
    """World segment poses of one sequence to the 24-dof representation.

    Parameters
    ----------
    pos_mm : ndarray of shape (T, 4, 3)
        World positions of body, head, left_foot, right_foot, mm.
    rot : ndarray of shape (T, 4, 3, 3)
        World rotations (segment to world).

    Returns
    -------
    frames : ndarray of shape (T, 24)
        Representation; frame 0 has zero displacement and heading change.
    start : StartPose
        Body ground-plane position and heading at frame 0.
    """
    pos_mm = np.asarray(pos_mm, dtype=float)
    rot = np.asarray(rot, dtype=float)
    _check_world_shapes(pos_mm, rot)
    T = pos_mm.shape[0]
    frames = np.zeros((T, N_DOF))
    heading, tilt = heading_and_tilt(rot[:, 0])
    step_xy = np.diff(pos_mm[:, 0, :2], axis=0)  # (T-1, 2)
    c, s = np.cos(heading[:-1]), np.sin(heading[:-1])
    frames[1:, 0] = c * step_xy[:, 0] + s * step_xy[:, 1]
    frames[1:, 1] = -s * step_xy[:, 0] + c * step_xy[:, 1]
    frames[:, 2] = pos_mm[:, 0, 2]
    frames[1:, 3] = wrap_angle(np.diff(heading))
    frames[:, 4:6] = tilt
    body_T = np.swapaxes(rot[:, 0], -1, -2)  # (T, 3, 3)
    for k in range(1, N_SEGMENTS):
        col = 6 * k
        frames[:, col:col + 3] = np.einsum("tij,tj->ti", body_T, pos_mm[:, k] - pos_mm[:, 0])
        frames[:, col + 3:col + 6] = rotmat_to_expmap(body_T @ rot[:, k])
    start = StartPose(xy_mm=pos_mm[0, 0, :2].copy(), heading_rad=float(heading[0]) if T else 0.0)
    return frames, start


def representation_to_world(frames: np.ndarray, start: StartPose) -> tuple[np.ndarray, np.ndarray]:
    """Integrate a 24-dof sequence back to world segment poses.

    Parameters
    ----------
    frames : ndarray of shape (T, 24)
        Representation of one sequence (frame 0's displacement and heading
        change are applied like any other frame, so they should be zero).
    start : StartPose
        Body ground-plane position and heading before frame 0's step.

    Returns
    -------
    pos_mm : ndarray of shape (T, 4, 3)
    rot : ndarray of shape (T, 4, 3, 3)
    """
    frames = np.asarray(frames, dtype=float)
    if frames.ndim != 2 or frames.shape[1] != N_DOF:
        raise ValueError(f"frames must have shape (T, 24), got {frames.shape}")
    T = frames.shape[0]
    heading = start.heading_rad + np.cumsum(frames[:, 3])
    heading_before = np.concatenate(([start.heading_rad], heading[:-1]))
    c, s = np.cos(heading_before), np.sin(heading_before)
    world_step = np.stack([c * frames[:, 0] - s * frames[:, 1], s * frames[:, 0] + c * frames[:, 1]], axis=1)
    pos = np.zeros((T, N_SEGMENTS, 3))
    rot = np.zeros((T, N_SEGMENTS, 3, 3))
    pos[:, 0, :2] = np.asarray(start.xy_mm, dtype=float) + np.cumsum(world_step, axis=0)
    pos[:, 0, 2] = frames[:, 2]
    tilt = np.zeros((T, 3))
    tilt[:, :2] = frames[:, 4:6]
    rot[:, 0] = rotz(heading) @ expmap_to_rotmat(tilt)
    for k in range(1, N_SEGMENTS):
        col = 6 * k
        pos[:, k] = pos[:, 0] + np.einsum("tij,tj->ti", rot[:, 0], frames[:, col:col + 3])
        rot[:, k] = rot[:, 0] @ expmap_to_rotmat(frames[:, col + 3:col + 6])
    return pos, rot


def expmap_to_rotmat_tuple(x: float, y: float, z: float) -> tuple:
    """Rotation matrix of exp map (x, y, z), row-major, as a 9-tuple of floats.

    Scalar twin of :func:`expmap_to_rotmat` for the per-frame path (no
    arrays), with the same small-angle series.
    """
    t2 = x * x + y * y + z * z
    if t2 < _SMALL_ANGLE_RAD * _SMALL_ANGLE_RAD:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        theta = math.sqrt(t2)
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / t2
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return (1.0 - b * (y * y + z * z), bxy - a * z, bxz + a * y,
            bxy + a * z, 1.0 - b * (x * x + z * z), byz - a * x,
            bxz - a * y, byz + a * x, 1.0 - b * (x * x + y * y))


def _matmul33(A: tuple, B: tuple) -> tuple:
    """Product of two row-major 3x3 matrices given as 9-tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


class BodyIntegrator:
    """Turn representation frames into world poses one frame at a time.

    The rig loop's counterpart of :func:`representation_to_world`: the same
    arithmetic on Python floats, written into buffers allocated here and
    then copied into the caller's arrays, so :meth:`step` allocates no
    arrays.

    Parameters
    ----------
    start : StartPose
        Ground-plane position and heading before the first step.
    """

    def __init__(self, start: StartPose):
        self._pos_flat = np.zeros(N_SEGMENTS * 3)
        self._rot_flat = np.zeros(N_SEGMENTS * 9)
        self._pos_view = self._pos_flat.reshape(N_SEGMENTS, 3)
        self._rot_view = self._rot_flat.reshape(N_SEGMENTS, 3, 3)
        self._pos_list = [0.0] * (N_SEGMENTS * 3)
        self._rot_list = [0.0] * (N_SEGMENTS * 9)
        self.reset(start)

    def reset(self, start: StartPose) -> None:
        """Restart integration from ``start``."""
        self._x_mm = float(start.xy_mm[0])
        self._y_mm = float(start.xy_mm[1])
        self._heading_rad = float(start.heading_rad)

    @property
    def heading_rad(self) -> float:
        """Body heading after the last step (not wrapped), rad."""
        return self._heading_rad

    def _advance_body(self, v: list) -> tuple:
        """Integrate the body's ground-plane step; return its rotation (9-tuple)."""
        c, s = math.cos(self._heading_rad), math.sin(self._heading_rad)
        self._x_mm += c * v[0] - s * v[1]
        self._y_mm += s * v[0] + c * v[1]
        self._heading_rad += v[3]
        c, s = math.cos(self._heading_rad), math.sin(self._heading_rad)
        t0, t1, t2, t3, t4, t5, t6, t7, t8 = expmap_to_rotmat_tuple(v[4], v[5], 0.0)
        return (c * t0 - s * t3, c * t1 - s * t4, c * t2 - s * t5,
                s * t0 + c * t3, s * t1 + c * t4, s * t2 + c * t5, t6, t7, t8)

    def step(self, frame: np.ndarray, out_pos: np.ndarray, out_rot: np.ndarray) -> None:
        """Advance one frame and write the world poses.

        Parameters
        ----------
        frame : ndarray of shape (24,)
            Un-normalised representation frame (float32 or float64).
        out_pos : ndarray of shape (4, 3)
            Receives world positions, mm.
        out_rot : ndarray of shape (4, 3, 3)
            Receives world rotations.
        """
        v = frame.tolist()
        body = self._advance_body(v)
        pos, rot = self._pos_list, self._rot_list
        x, y, z = self._x_mm, self._y_mm, v[2]
        pos[0], pos[1], pos[2] = x, y, z
        rot[0:9] = body
        b0, b1, b2, b3, b4, b5, b6, b7, b8 = body
        for k in range(1, N_SEGMENTS):
            col = 6 * k
            px, py, pz = v[col], v[col + 1], v[col + 2]
            pos[3 * k] = x + b0 * px + b1 * py + b2 * pz
            pos[3 * k + 1] = y + b3 * px + b4 * py + b5 * pz
            pos[3 * k + 2] = z + b6 * px + b7 * py + b8 * pz
            rot[9 * k:9 * k + 9] = _matmul33(body, expmap_to_rotmat_tuple(v[col + 3], v[col + 4], v[col + 5]))
        self._pos_flat[:] = pos
        self._rot_flat[:] = rot
        np.copyto(out_pos, self._pos_view, casting="same_kind")
        np.copyto(out_rot, self._rot_view, casting="same_kind")
