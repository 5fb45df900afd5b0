"""Per-frame bone matrices of the pigeon mesh from the 4 segment world poses.

Allocation-free in steady state: every array, and every view into one, is
made in :class:`PigeonSkeleton`'s constructor; :meth:`PigeonSkeleton.update`
only calls ufuncs with ``out=`` on them (no slicing, no ``einsum``, no
Python-level numpy wrappers), so a frame creates no arrays or views. (numpy's
ufunc iterators still take transient C scratch, ~1.3 KB peak per frame as
tracemalloc measures it, freed within the call; nothing is retained.) The result is a fixed ``(BONE_COUNT, 4, 4)``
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

import numpy as np

from controller.render.mesh import rot_y
from controller.render.pigeon_model import (
    BODY_BONE, BONE_COUNT, HEAD_BONE, LEG_FIRST_BONE, NECK_FIRST_BONE, NECK_RINGS,
    PigeonDimensions,
)


class _RowOps:
    """Row-wise unit-length and dot products over fixed (n, 3) buffers."""

    def __init__(self, n: int):
        self.sq = np.zeros((n, 3))
        self.dot = np.zeros(n)
        self.dot_col = self.dot[:, None]

    def row_dot(self, a: np.ndarray, b: np.ndarray) -> None:
        """``self.dot[i] = a[i] · b[i]``; (n, 3) each."""
        np.multiply(a, b, out=self.sq)
        np.add.reduce(self.sq, axis=1, out=self.dot)

    def normalise(self, v: np.ndarray) -> None:
        """Scale the rows of ``v`` (n, 3) to unit length in place (uses ``dot``)."""
        self.row_dot(v, v)
        np.sqrt(self.dot, out=self.dot)
        np.maximum(self.dot, 1e-9, out=self.dot)
        np.divide(v, self.dot_col, out=v)


class _Cross:
    """``out = a × b`` row-wise for fixed (n, 3) arrays; ``out`` must not alias them."""

    def __init__(self, a: np.ndarray, b: np.ndarray, out: np.ndarray):
        self.tmp = np.zeros(len(out))
        self.terms = [(a[:, j], b[:, k], a[:, k], b[:, j], out[:, i])
                      for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1))]

    def __call__(self) -> None:
        for aj, bk, ak, bj, out_i in self.terms:
            np.multiply(aj, bk, out=out_i)
            np.multiply(ak, bj, out=self.tmp)
            np.subtract(out_i, self.tmp, out=out_i)


def _bezier_bases(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Bernstein weights (n, 4) and their t-derivatives (n, 4) at ``t`` (n,)."""
    s = 1.0 - t
    basis = np.column_stack([s ** 3, 3 * s ** 2 * t, 3 * s * t ** 2, t ** 3])
    deriv = np.column_stack([-3 * s ** 2, 3 * s ** 2 - 6 * s * t, 6 * s * t - 3 * t ** 2,
                             3 * t ** 2])
    return basis, deriv


class _FrameWriter:
    """Writes n orthonormal bone frames (x along a direction, y near a hint) into ``out``.

    ``out`` (n, 4, 4) is a column-major view into the bone array.
    """

    def __init__(self, out: np.ndarray):
        n = len(out)
        self.x, self.y, self.z = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        self.ops = _RowOps(n)
        self.cross = _Cross(self.x, self.y, self.z)
        self.columns = (out[:, 1, :3], out[:, 2, :3], out[:, 3, :3])
        self.out_x = out[:, 0, :3]

    def write(self, x_dir: np.ndarray, y_hint: np.ndarray, origin: np.ndarray,
              scale_col: np.ndarray | None = None) -> None:
        """Frames from ``x_dir``, ``y_hint``, ``origin`` (n, 3) world mm; x scaled by ``scale_col`` (n, 1)."""
        np.positive(x_dir, out=self.x)
        self.ops.normalise(self.x)
        self.ops.row_dot(y_hint, self.x)
        np.multiply(self.x, self.ops.dot_col, out=self.y)
        np.subtract(y_hint, self.y, out=self.y)
        self.ops.normalise(self.y)
        self.cross()
        if scale_col is None:
            np.positive(self.x, out=self.out_x)
        else:
            np.multiply(self.x, scale_col, out=self.out_x)
        col_y, col_z, col_origin = self.columns
        np.positive(self.y, out=col_y)
        np.positive(self.z, out=col_z)
        np.positive(origin, out=col_origin)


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
        self._body_in, self._body_rot = self._rot_in[0], self._rot[0]
        self._head_rot, self._head_pos = self._rot[1], self._pos[1]
        foot = LEG_FIRST_BONE + 2
        # (rotation block view, origin column view, R, p) of each rigid bone
        self._rigid = [(self.bones[b, :3, :3], self.bones[b, 3, :3], self._rot[s].T, self._pos[s])
                       for b, s in ((BODY_BONE, 0), (HEAD_BONE, 1), (foot, 2), (foot + 3, 3))]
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
        self._ctrl_rows = tuple(self._ctrl)
        self._side_ends = np.zeros((2, 3))
        self._side_sources = ((self._side_ends[0], self._rot[0][:, 1]),
                              (self._side_ends[1], self._rot[1][:, 1]))
        self._ring_pos = np.zeros((NECK_RINGS, 3))
        self._ring_tan = np.zeros((NECK_RINGS, 3))
        self._ring_side = np.zeros((NECK_RINGS, 3))
        self._v3 = np.zeros(3)
        self._sq3 = np.zeros(3)
        self._handle = np.zeros(())
        self._neck_frames = _FrameWriter(self.bones[NECK_FIRST_BONE:NECK_FIRST_BONE + NECK_RINGS])

    def _init_legs(self, d: PigeonDimensions) -> None:
        self._hips_local = np.array([d.hip_mm, (d.hip_mm[0], -d.hip_mm[1], d.hip_mm[2])], float)
        self._ankle_local = np.asarray(d.ankle_mm, float)
        two = lambda: np.zeros((2, 3))  # noqa: E731
        self._hip, self._ankle, self._knee, self._seg = two(), two(), two(), two()
        self._reach, self._bend = two(), two()    # hip -> ankle (then unit); heel direction
        self._back, self._side = two(), two()     # body -x and body y, for both legs
        self._leg_sources = ((self._back[0], self._rot[0][:, 0]), (self._back[1], self._rot[0][:, 0]),
                             (self._side[0], self._rot[0][:, 1]), (self._side[1], self._rot[0][:, 1]))
        self._body_rot_t = self._rot[0].T
        self._feet_rot, self._feet_pos = self._rot[2:4], self._pos[2:4]
        self._body_pos = self._pos[0]
        self._ops = _RowOps(2)
        self._dist, self._stretch, self._along, self._height, self._tmp2 = (
            np.zeros(2) for _ in range(5))
        self._stretch_col = self._stretch[:, None]
        self._along_col = self._along[:, None]
        self._height_col = self._height[:, None]
        self._tmp2_col = self._tmp2[:, None]
        self._dist_col = self._dist[:, None]
        self._tibia_frames = _FrameWriter(self.bones[LEG_FIRST_BONE:LEG_FIRST_BONE + 6:3])
        self._tarsus_frames = _FrameWriter(self.bones[LEG_FIRST_BONE + 1:LEG_FIRST_BONE + 6:3])

    def update(self, pos_mm: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Recompute :attr:`bones` from segment poses ``pos_mm`` (4, 3) and ``rot`` (4, 3, 3).

        Returns :attr:`bones` (the same array every call).
        """
        np.positive(pos_mm, out=self._pos)
        np.positive(rot, out=self._rot_in)
        np.positive(self._rot_in, out=self._rot)
        np.matmul(self._body_in, self._unpitch, out=self._body_rot)
        for block, origin, R_t, p in self._rigid:
            np.positive(R_t, out=block)
            np.positive(p, out=origin)
        self._update_neck()
        self._update_legs()
        return self.bones

    def _update_neck(self) -> None:
        R_b, R_h = self._body_rot, self._head_rot
        c0, c1, c2, c3 = self._ctrl_rows
        np.matmul(R_b, self._neck_base, out=c0)
        np.add(c0, self._body_pos, out=c0)
        np.matmul(R_h, self._neck_end, out=c3)
        np.add(c3, self._head_pos, out=c3)
        np.subtract(c3, c0, out=self._v3)          # handle length: a third of the chord
        np.multiply(self._v3, self._v3, out=self._sq3)
        np.add.reduce(self._sq3, axis=0, out=self._handle)
        np.sqrt(self._handle, out=self._handle)
        np.multiply(self._handle, 1.0 / 3.0, out=self._handle)
        np.matmul(R_b, self._neck_base_dir, out=self._v3)
        np.multiply(self._v3, self._handle, out=self._v3)
        np.add(c0, self._v3, out=c1)
        np.matmul(R_h, self._neck_end_dir, out=self._v3)
        np.multiply(self._v3, self._handle, out=self._v3)
        np.subtract(c3, self._v3, out=c2)
        np.matmul(self._basis, self._ctrl, out=self._ring_pos)
        np.matmul(self._dbasis, self._ctrl, out=self._ring_tan)
        for dst, src in self._side_sources:
            np.positive(src, out=dst)
        np.matmul(self._side_blend, self._side_ends, out=self._ring_side)
        self._neck_frames.write(self._ring_tan, self._ring_side, self._ring_pos)

    def _update_legs(self) -> None:
        d = self.dims
        np.matmul(self._hips_local, self._body_rot_t, out=self._hip)
        np.add(self._hip, self._body_pos, out=self._hip)
        np.matmul(self._feet_rot, self._ankle_local, out=self._ankle)
        np.add(self._ankle, self._feet_pos, out=self._ankle)
        for dst, src in self._leg_sources:
            np.positive(src, out=dst)
        np.negative(self._back, out=self._back)
        self._solve_knees(d.tibia_mm, d.tarsus_mm)
        np.subtract(self._knee, self._hip, out=self._seg)
        self._tibia_frames.write(self._seg, self._side, self._hip, self._stretch_col)
        np.subtract(self._ankle, self._knee, out=self._seg)
        self._tarsus_frames.write(self._seg, self._side, self._knee, self._stretch_col)

    def _solve_knees(self, upper_mm: float, lower_mm: float) -> None:
        """Two-bone IK: heel positions ``_knee`` (2, 3) and bone ``_stretch`` (2,)."""
        ops = self._ops
        np.subtract(self._ankle, self._hip, out=self._reach)
        ops.row_dot(self._reach, self._reach)
        np.sqrt(ops.dot, out=self._dist)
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
        ops.row_dot(self._back, self._reach)
        np.multiply(self._reach, ops.dot_col, out=self._bend)
        np.subtract(self._back, self._bend, out=self._bend)
        ops.normalise(self._bend)
        np.multiply(self._reach, self._along_col, out=self._knee)
        np.add(self._knee, self._hip, out=self._knee)
        np.multiply(self._bend, self._height_col, out=self._bend)
        np.add(self._knee, self._bend, out=self._knee)
