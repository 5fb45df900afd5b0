"""Head-tracked perspective: the off-axis camera follows the live bird's eye.

The display geometry (calibration's ``geometry`` section, Kooima's generalised
perspective projection, :mod:`calibration.geometry`) puts the camera at one
calibrated eye position, so the virtual bird is life-size and in the right
place for a viewer there. With ``tracking.head_perspective`` the eye is the
tracked one instead, per slot: the live bird's tracked pose (its head's rigid
body) plus ``tracking.eye_offset_mm`` in that body's frame. The frustum then
always passes through the screen's edges from where the bird really is, so
the virtual bird stays put in the room as the live bird moves its head
(motion parallax). Without a fresh sample, outside closed-loop mode, or when
the tracked eye is not at least ``near`` in front of the screen plane, the
calibrated eye is used.
"""

from __future__ import annotations

import numpy as np

from calibration.geometry import frustum_matrix_into


class HeadCamera:
    """Per-slot view and projection matrices from an eye position (allocation-free per update).

    Parameters
    ----------
    corners_mm : ndarray (3, 3)
        Screen corners lower-left, lower-right, upper-left (world mm).
    static_eye_mm : ndarray (3,)
        The calibrated eye (world mm).
    near_mm, far_mm : float
    eye_offset_mm : ndarray (3,)
        The eye in the tracked body's frame (mm): x forward, y left, z up.

    Attributes
    ----------
    view, proj : ndarray (4, 4) float32
        The current camera (column-vector convention, as ``RenderTarget.set_camera``).
    """

    def __init__(self, corners_mm, static_eye_mm, near_mm: float, far_mm: float, eye_offset_mm=(0.0, 0.0, 0.0)):
        pa, pb, pc = (np.asarray(c, dtype=np.float64) for c in corners_mm)
        vr = (pb - pa) / np.linalg.norm(pb - pa)
        vu = (pc - pa) / np.linalg.norm(pc - pa)
        vn = np.cross(vr, vu)
        vn /= np.linalg.norm(vn)
        self._axes = np.stack([vr, vu, vn])  # (3, 3) rows: right, up, normal
        self._corners = np.stack([pa, pb, pc])
        self.near, self.far = float(near_mm), float(far_mm)
        self.static_eye = np.asarray(static_eye_mm, dtype=np.float64).reshape(3)
        self.offset = [float(v) for v in eye_offset_mm]
        self.view = np.eye(4, dtype=np.float32)
        self.proj = np.zeros((4, 4), dtype=np.float32)
        self._eye = np.zeros(3)
        self._rel = np.zeros((3, 3))
        self._dots = np.zeros((3, 3))
        self._tmp3 = np.zeros(3)
        self._set(self.static_eye)

    @classmethod
    def from_geometry(cls, geometry, eye_offset_mm=(0.0, 0.0, 0.0)) -> "HeadCamera":
        """From a :class:`calibration.geometry.DisplayGeometry`."""
        from calibration.geometry import eye_position_mm, screen_corners_mm
        return cls(screen_corners_mm(geometry), eye_position_mm(geometry), geometry.near_mm, geometry.far_mm,
                   eye_offset_mm)

    def update(self, tracked: bool, pose: np.ndarray, eye_out: np.ndarray) -> None:
        """The camera for a slot; ``pose`` (7,) the live bird's world pose; the eye used -> ``eye_out`` (3,)."""
        if tracked:
            x, y, z, w, qx, qy, qz = (float(v) for v in pose)
            ox, oy, oz = self.offset
            # p + R(q) offset, R of the unit quaternion (w, qx, qy, qz)
            e = self._eye
            e[0] = x + (1 - 2 * (qy * qy + qz * qz)) * ox + 2 * (qx * qy - w * qz) * oy + 2 * (qx * qz + w * qy) * oz
            e[1] = y + 2 * (qx * qy + w * qz) * ox + (1 - 2 * (qx * qx + qz * qz)) * oy + 2 * (qy * qz - w * qx) * oz
            e[2] = z + 2 * (qx * qz - w * qy) * ox + 2 * (qy * qz + w * qx) * oy + (1 - 2 * (qx * qx + qy * qy)) * oz
            if self._distance(e) >= self.near:
                self._set(e)
                eye_out[:] = e
                return
        self._set(self.static_eye)
        eye_out[:] = self.static_eye

    def _distance(self, eye: np.ndarray) -> float:
        """Eye -> screen plane along the normal (mm; > 0 on the viewing side)."""
        np.subtract(eye, self._corners[0], out=self._tmp3)
        return float(self._tmp3 @ self._axes[2])

    def _set(self, eye: np.ndarray) -> None:
        """Kooima: the frustum through the screen's edges from ``eye``, into ``view``/``proj``."""
        np.subtract(self._corners, eye, out=self._rel)  # rows va, vb, vc
        np.matmul(self._rel, self._axes.T, out=self._dots)  # [i, j] = v_i . axis_j
        d = -float(self._dots[0, 2])
        s = self.near / d
        left, right = self._dots[0, 0] * s, self._dots[1, 0] * s
        bottom, top = self._dots[0, 1] * s, self._dots[2, 1] * s
        frustum_matrix_into(self.proj, left, right, bottom, top, self.near, self.far)
        self.view[:3, :3] = self._axes
        np.matmul(self._axes, eye, out=self._tmp3)
        self.view[:3, 3] = -self._tmp3
