"""Per-frame bone matrices of the pigeon mesh from the 4 segment world poses.

Allocation-free in steady state: every array is allocated in
:class:`PigeonSkeleton`'s constructor and each :meth:`PigeonSkeleton.update`
writes into them with ``out=``. The result is a fixed ``(BONE_COUNT, 4, 4)``
float32 array laid out **column-major** (``bones[b, c, :]`` is column ``c``
of bone ``b``'s 4×4 model matrix), ready for ``buffer.write`` into the
shader's ``std140`` uniform block.

- body: the body segment pose with its constant frame pitch undone
  (``PigeonDimensions.body_frame_pitch_deg``); head, feet: the segment poses;
- neck: ``NECK_RINGS`` ring frames along a cubic Bézier from the body's neck
  base to the skull, tangent to both, each ring's x axis along the curve;
- legs: two-bone IK from the hip (body frame) to the ankle (foot frame); the
  heel (intertarsal joint) bends backwards, as a bird's does. Where the foot
  is farther than the leg length both bones stretch (uniformly along x).
"""

from __future__ import annotations

import math

import numpy as np

from controller.render.mesh import rot_y
from controller.render.pigeon_model import (
    BODY_BONE, BONE_COUNT, HEAD_BONE, LEG_FIRST_BONE, NECK_FIRST_BONE, NECK_RINGS,
    PigeonDimensions,
)


def _normalise_rows(v: np.ndarray, norm: np.ndarray, norm_col: np.ndarray) -> None:
    """Scale the rows of ``v`` (n, 3) to unit length in place; ``norm`` (n,) scratch, ``norm_col`` its (n, 1) view."""
    np.einsum("ij,ij->i", v, v, out=norm)
    np.sqrt(norm, out=norm)
    np.maximum(norm, 1e-9, out=norm)
    np.divide(v, norm_col, out=v)


def _cross_rows(a: np.ndarray, b: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> None:
    """``out = a × b`` row-wise; (n, 3) each, ``tmp`` (n,) scratch; ``out`` must not alias."""
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(a[:, j], b[:, k], out=out[:, i])
        np.multiply(a[:, k], b[:, j], out=tmp)
        np.subtract(out[:, i], tmp, out=out[:, i])


def _bezier_bases(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Bernstein weights (n, 4) and their t-derivatives (n, 4) at ``t`` (n,)."""
    s = 1.0 - t
    basis = np.column_stack([s ** 3, 3 * s ** 2 * t, 3 * s * t ** 2, t ** 3])
    deriv = np.column_stack([-3 * s ** 2, 3 * s ** 2 - 6 * s * t, 6 * s * t - 3 * t ** 2,
                             3 * t ** 2])
    return basis, deriv


class _FrameBuilder:
    """Writes orthonormal bone frames (x along a direction, y near a hint) for n bones."""

    def __init__(self, n: int):
        self.x = np.zeros((n, 3))
        self.y = np.zeros((n, 3))
        self.z = np.zeros((n, 3))
        self.dot = np.zeros(n)
        self.dot_col = self.dot[:, None]
        self.norm = np.zeros(n)
        self.norm_col = self.norm[:, None]
        self.tmp = np.zeros(n)

    def write(self, x_dir, y_hint, origin, scale_col, out) -> None:
        """Fill ``out`` (n, 4, 4) column-major: x (scaled by ``scale_col`` (n, 1)), y, z, origin.

        ``x_dir``, ``y_hint``, ``origin``: (n, 3) world mm; ``scale_col`` may be None (1).
        """
        np.copyto(self.x, x_dir)
        _normalise_rows(self.x, self.norm, self.norm_col)
        np.einsum("ij,ij->i", y_hint, self.x, out=self.dot)
        np.multiply(self.x, self.dot_col, out=self.y)
        np.subtract(y_hint, self.y, out=self.y)
        _normalise_rows(self.y, self.norm, self.norm_col)
        _cross_rows(self.x, self.y, self.z, self.tmp)
        if scale_col is None:
            out[:, 0, :3] = self.x
        else:
            np.multiply(self.x, scale_col, out=out[:, 0, :3])
        out[:, 1, :3] = self.y
        out[:, 2, :3] = self.z
        out[:, 3, :3] = origin


class PigeonSkeleton:
    """Bone matrices of the pigeon mesh, recomputed per frame without allocating.

    Parameters
    ----------
    dims : PigeonDimensions, optional
        Attachment points and leg lengths (mm).

    Attributes
    ----------
    bones : ndarray of shape (BONE_COUNT, 4, 4) float32
        Column-major model matrices (bone local mm -> world mm), rewritten by
        :meth:`update`.
    """

    def __init__(self, dims: PigeonDimensions | None = None):
        d = dims or PigeonDimensions()
        self.dims = d
        self.bones = np.zeros((BONE_COUNT, 4, 4), dtype=np.float32)
        self.bones[:, 3, 3] = 1.0
        self._pos = np.zeros((4, 3))
        self._rot_in = np.zeros((4, 3, 3))
        self._rot = np.zeros((4, 3, 3))           # body row: anatomy frame (pitch undone)
        self._unpitch = rot_y(-d.body_frame_pitch_deg)
        self._init_neck(d)
        self._init_legs(d)

    def _init_neck(self, d: PigeonDimensions) -> None:
        self._neck_base = np.asarray(d.neck_base_mm, float)
        self._neck_base_dir = np.asarray(d.neck_base_dir, float) / np.linalg.norm(d.neck_base_dir)
        self._neck_end = np.asarray(d.neck_end_mm, float)
        self._neck_end_dir = np.asarray(d.neck_end_dir, float) / np.linalg.norm(d.neck_end_dir)
        t = np.linspace(0.0, 1.0, NECK_RINGS)
        self._basis, self._dbasis = _bezier_bases(t)
        self._side_blend = np.column_stack([1.0 - t, t])           # (R, 2) body y -> head y
        self._ctrl = np.zeros((4, 3))
        self._side_ends = np.zeros((2, 3))
        self._ring_pos = np.zeros((NECK_RINGS, 3))
        self._ring_tan = np.zeros((NECK_RINGS, 3))
        self._ring_side = np.zeros((NECK_RINGS, 3))
        self._v3 = np.zeros(3)
        self._neck_frames = _FrameBuilder(NECK_RINGS)
        self._neck_out = self.bones[NECK_FIRST_BONE:NECK_FIRST_BONE + NECK_RINGS]

    def _init_legs(self, d: PigeonDimensions) -> None:
        self._hips_local = np.array([d.hip_mm, (d.hip_mm[0], -d.hip_mm[1], d.hip_mm[2])], float)
        self._ankle_local = np.asarray(d.ankle_mm, float)
        self._hip = np.zeros((2, 3))
        self._ankle = np.zeros((2, 3))
        self._knee = np.zeros((2, 3))
        self._reach = np.zeros((2, 3))       # hip -> ankle, then its unit vector
        self._bend = np.zeros((2, 3))        # heel direction, orthogonal to reach
        self._back = np.zeros((2, 3))        # body -x for both legs
        self._side = np.zeros((2, 3))        # body y for both legs
        self._seg = np.zeros((2, 3))
        self._dist = np.zeros(2)
        self._dist_col = self._dist[:, None]
        self._stretch = np.zeros(2)
        self._stretch_col = self._stretch[:, None]
        self._along = np.zeros(2)
        self._along_col = self._along[:, None]
        self._height = np.zeros(2)
        self._height_col = self._height[:, None]
        self._tmp2 = np.zeros(2)
        self._tmp2_col = self._tmp2[:, None]
        self._leg_frames = _FrameBuilder(2)
        self._tibia_out = self.bones[LEG_FIRST_BONE:LEG_FIRST_BONE + 6:3]
        self._tarsus_out = self.bones[LEG_FIRST_BONE + 1:LEG_FIRST_BONE + 6:3]
        self._foot_out = self.bones[LEG_FIRST_BONE + 2:LEG_FIRST_BONE + 6:3]

    def update(self, pos_mm: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Recompute :attr:`bones` from segment poses ``pos_mm`` (4, 3) and ``rot`` (4, 3, 3).

        Returns :attr:`bones` (the same array every call).
        """
        np.copyto(self._pos, pos_mm)
        np.copyto(self._rot_in, rot)
        np.copyto(self._rot, self._rot_in)
        np.matmul(self._rot_in[0], self._unpitch, out=self._rot[0])
        for bone, seg in ((BODY_BONE, 0), (HEAD_BONE, 1)):
            self._write_rigid(self.bones[bone], seg)
        self._update_neck()
        self._update_legs()
        return self.bones

    def _write_rigid(self, out: np.ndarray, seg: int) -> None:
        np.copyto(out[:3, :3], self._rot[seg].T)
        out[3, :3] = self._pos[seg]

    def _update_neck(self) -> None:
        R_b, R_h, c = self._rot[0], self._rot[1], self._ctrl
        np.matmul(R_b, self._neck_base, out=c[0])
        np.add(c[0], self._pos[0], out=c[0])
        np.matmul(R_h, self._neck_end, out=c[3])
        np.add(c[3], self._pos[1], out=c[3])
        np.subtract(c[3], c[0], out=self._v3)
        handle = math.sqrt(float(np.dot(self._v3, self._v3))) / 3.0
        np.matmul(R_b, self._neck_base_dir, out=self._v3)
        np.multiply(self._v3, handle, out=self._v3)
        np.add(c[0], self._v3, out=c[1])
        np.matmul(R_h, self._neck_end_dir, out=self._v3)
        np.multiply(self._v3, handle, out=self._v3)
        np.subtract(c[3], self._v3, out=c[2])
        np.matmul(self._basis, c, out=self._ring_pos)
        np.matmul(self._dbasis, c, out=self._ring_tan)
        self._side_ends[0] = R_b[:, 1]
        self._side_ends[1] = R_h[:, 1]
        np.matmul(self._side_blend, self._side_ends, out=self._ring_side)
        self._neck_frames.write(self._ring_tan, self._ring_side, self._ring_pos, None,
                                self._neck_out)

    def _update_legs(self) -> None:
        d, R_b = self.dims, self._rot[0]
        np.matmul(self._hips_local, R_b.T, out=self._hip)
        np.add(self._hip, self._pos[0], out=self._hip)
        np.matmul(self._rot[2:4], self._ankle_local, out=self._ankle)
        np.add(self._ankle, self._pos[2:4], out=self._ankle)
        np.negative(R_b[:, 0], out=self._back[0])
        self._back[1] = self._back[0]
        self._side[0] = R_b[:, 1]
        self._side[1] = R_b[:, 1]
        self._solve_knees(d.tibia_mm, d.tarsus_mm)
        np.subtract(self._knee, self._hip, out=self._seg)
        self._leg_frames.write(self._seg, self._side, self._hip, self._stretch_col,
                               self._tibia_out)
        np.subtract(self._ankle, self._knee, out=self._seg)
        self._leg_frames.write(self._seg, self._side, self._knee, self._stretch_col,
                               self._tarsus_out)
        for k in range(2):
            self._write_rigid(self._foot_out[k], 2 + k)

    def _solve_knees(self, upper_mm: float, lower_mm: float) -> None:
        """Two-bone IK: heel positions ``_knee`` (2, 3) and bone ``_stretch`` (2,)."""
        np.subtract(self._ankle, self._hip, out=self._reach)
        np.einsum("ij,ij->i", self._reach, self._reach, out=self._dist)
        np.sqrt(self._dist, out=self._dist)
        np.maximum(self._dist, 1e-6, out=self._dist)
        np.divide(self._reach, self._dist_col, out=self._reach)   # unit hip -> ankle
        np.divide(self._dist, 0.999 * (upper_mm + lower_mm), out=self._stretch)
        np.maximum(self._stretch, 1.0, out=self._stretch)
        # law of cosines with stretched bones: along = (a² - b² + d²) / 2d
        np.multiply(self._dist, self._dist, out=self._along)
        np.multiply(self._stretch, self._stretch, out=self._tmp2)
        np.multiply(self._tmp2, upper_mm ** 2 - lower_mm ** 2, out=self._tmp2)
        np.add(self._along, self._tmp2, out=self._along)
        np.divide(self._along, self._dist, out=self._along)
        np.multiply(self._along, 0.5, out=self._along)
        np.multiply(self._stretch, upper_mm, out=self._height)
        np.multiply(self._height, self._height, out=self._height)
        np.multiply(self._along, self._along, out=self._tmp2)
        np.subtract(self._height, self._tmp2, out=self._height)
        np.maximum(self._height, 0.0, out=self._height)
        np.sqrt(self._height, out=self._height)
        # bend direction: body-backwards, made orthogonal to the reach
        np.einsum("ij,ij->i", self._back, self._reach, out=self._tmp2)
        np.multiply(self._reach, self._tmp2_col, out=self._bend)
        np.subtract(self._back, self._bend, out=self._bend)
        _normalise_rows(self._bend, self._tmp2, self._tmp2_col)
        np.multiply(self._reach, self._along_col, out=self._knee)
        np.add(self._knee, self._hip, out=self._knee)
        np.multiply(self._bend, self._height_col, out=self._bend)
        np.add(self._knee, self._bend, out=self._knee)
