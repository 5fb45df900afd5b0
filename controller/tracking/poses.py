"""Small pose helpers of the tracking input: unit quaternions (w, x, y, z) and rigid transforms.

A tracked pose is 7 numbers: position (mm) and a unit quaternion (w, x, y, z)
that maps the rigid body's frame (x forward, y left, z up, as the segment
frames of docs/ARCHITECTURE.md) to the mocap or world frame.
"""

from __future__ import annotations

import math

import numpy as np


def quat_from_rotmat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) (w, x, y, z), w >= 0, of a rotation matrix ``R`` (3, 3)."""
    m = np.asarray(R, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + m[i, i] - m[j, j] - m[k, k], 1e-300))
        q = [0.0] * 4
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    out = np.array(q) / math.sqrt(sum(c * c for c in q))
    return -out if out[0] < 0 else out


def rotmat_from_quat(q) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (4,) (w, x, y, z) (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` (4,) of quaternions (w, x, y, z): rotation b, then a."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def heading_of(qw: float, qx: float, qy: float, qz: float) -> float:
    """Heading (rad, about world z) of the body's x axis for a unit quaternion; Python floats only."""
    return math.atan2(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qy * qy + qz * qz))


class RigidTransform:
    """``p_world = R p_mocap + t`` and ``q_world = q_R * q_mocap`` (mocap frame -> world frame).

    Parameters
    ----------
    rotation : ndarray (3, 3)
        Proper rotation.
    translation_mm : ndarray (3,)
    """

    def __init__(self, rotation, translation_mm):
        self.R = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(translation_mm, dtype=np.float64).reshape(3)
        self.q = quat_from_rotmat(self.R)

    @classmethod
    def identity(cls) -> "RigidTransform":
        return cls(np.eye(3), np.zeros(3))

    def apply(self, pose: np.ndarray, out: np.ndarray) -> None:
        """Map ``pose`` (7,) (mm, quaternion in the mocap frame) into ``out`` (7,) (world frame)."""
        out[:3] = self.R @ pose[:3] + self.t
        q = quat_multiply(self.q, pose[3:7])
        out[3:7] = q / np.linalg.norm(q)

    def as_dict(self) -> dict:
        return {"rotation": self.R.tolist(), "translation_mm": self.t.tolist()}
