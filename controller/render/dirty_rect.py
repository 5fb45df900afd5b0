"""Partial redraw: the screen rectangle that changes from one frame to the next.

The background is static, so a frame only has to redraw where the bird is
now and where it was in the last frame. :class:`BirdScreenBounds` bounds the
skinned bird on screen: each bone's vertices (bone-local mm) have a box whose
8 corners are moved by the bone matrix and projected with the camera; the
convex hull of a box holds the bone's vertices, and a perspective projection
maps it into the hull of the projected corners while every corner is in front
of the camera (clip w > 0), so the rectangle of the projected corners,
rounded outwards and padded, holds every pixel the bird covers.
:class:`DirtyRect` keeps the last frame's rectangle and returns the scissor
box of a frame (last ∪ this) or ``None`` when the whole framebuffer must be
redrawn: on the first frame, after :meth:`DirtyRect.invalidate` (camera,
gamma LUT or background changed), when the framebuffer is another one, and
when a box corner is not in front of the camera, and when the box would
cover more than ``FULL_REDRAW_FRACTION`` of the framebuffer (a whole clear is
cheaper then, and the picture is the same either way).

Invariant between frames: outside the last rectangle the framebuffer holds
the cleared background (colour and depth), so a partial redraw is pixel for
pixel the full redraw.

Per frame, only ufuncs with ``out=`` on buffers made at start-up (and a
few Python ints for the scissor tuple).
"""

from __future__ import annotations

import numpy as np

#: extra pixels around the bounds (float rounding; the bounds are already conservative)
PAD_PX = 2
#: redraw everything when the dirty box exceeds this fraction of the framebuffer: llvmpipe
#: clears a scissored box at ~5 ns/px (a quad), the whole framebuffer at ~1.5 ns/px
FULL_REDRAW_FRACTION = 0.25
_MIN_W = 1e-6   # clip w at or below this: a corner is at or behind the eye


def bone_box_corners(positions_mm: np.ndarray, bone: np.ndarray, bone_count: int) -> np.ndarray:
    """Homogeneous corners of each bone's vertex bounding box.

    Parameters
    ----------
    positions_mm : ndarray of shape (N, 3)
        Vertex positions, bone-local mm.
    bone : ndarray of shape (N,)
        Bone index of each vertex.
    bone_count : int

    Returns
    -------
    ndarray of shape (bone_count, 8, 4) float64
        Row ``[b, k]`` is corner ``k`` (x, y, z, 1); a bone without vertices
        gets 8 copies of its origin.
    """
    corners = np.zeros((bone_count, 8, 4))
    corners[..., 3] = 1.0
    index = np.asarray(bone).astype(int)
    pick = np.array([[(k >> axis) & 1 for axis in range(3)] for k in range(8)], bool)
    for b in range(bone_count):
        points = positions_mm[index == b]
        if len(points):
            corners[b, :, :3] = np.where(pick, points.max(axis=0), points.min(axis=0))
    return corners


class BirdScreenBounds:
    """Conservative pixel rectangle of the skinned bird for given bone matrices.

    Parameters
    ----------
    corners : ndarray of shape (B, 8, 4)
        From :func:`bone_box_corners`.
    size_px : (int, int)
        Framebuffer (width, height).
    pad_px : int

    Attributes
    ----------
    rect : ndarray of shape (4,) float64
        x0, y0, x1, y1 in GL window pixels (origin bottom-left, x1/y1
        exclusive), clamped to the framebuffer; valid after :meth:`update`
        returned True.
    """

    def __init__(self, corners: np.ndarray, size_px: tuple[int, int], pad_px: int = PAD_PX):
        bone_count = len(corners)
        self._corners = np.ascontiguousarray(corners, dtype=np.float64)
        self._bones = np.zeros((bone_count, 4, 4))
        self._world = np.zeros((bone_count, 8, 4))
        self._world_rows = self._world.reshape(-1, 4)
        self._clip = np.zeros((bone_count * 8, 4))
        self._clip_xy, self._clip_w = self._clip[:, :2], self._clip[:, 3:]
        self._ndc = np.zeros((bone_count * 8, 2))
        self._pv_t = np.eye(4)                       # (proj @ view).T, for row vectors
        self._w_min = np.zeros(())
        self.rect = np.zeros(4)
        self._lo, self._hi = self.rect[:2], self.rect[2:]
        self._finite = np.zeros(4, bool)
        width, height = size_px
        self._half_size = np.array([width, height], float) / 2.0
        self._limit = np.array([width, height], float)
        self._pad = float(pad_px)

    def set_camera(self, view: np.ndarray, proj: np.ndarray) -> None:
        """``view``, ``proj``: (4, 4), column-vector convention (camera.py)."""
        np.copyto(self._pv_t, (np.asarray(proj, float) @ np.asarray(view, float)).T)

    def update(self, bones: np.ndarray) -> bool:
        """Bound the bird posed by ``bones`` (B, 4, 4) column-major; False if it cannot be bounded."""
        np.copyto(self._bones, bones)
        np.matmul(self._corners, self._bones, out=self._world)   # row p @ M^T, M^T as stored
        np.matmul(self._world_rows, self._pv_t, out=self._clip)
        np.minimum.reduce(self._clip_w, axis=None, out=self._w_min)
        if not self._w_min > _MIN_W:                             # also False for NaN
            return False
        np.divide(self._clip_xy, self._clip_w, out=self._ndc)
        np.minimum.reduce(self._ndc, axis=0, out=self._lo)
        np.maximum.reduce(self._ndc, axis=0, out=self._hi)
        self._to_pixels(self._lo, np.floor, -self._pad)
        self._to_pixels(self._hi, np.ceil, self._pad)
        np.isfinite(self.rect, out=self._finite)
        return bool(self._finite.all())

    def _to_pixels(self, ndc: np.ndarray, rounding, pad: float) -> None:
        """NDC (2,) -> padded, rounded, clamped window pixels, in place."""
        np.add(ndc, 1.0, out=ndc)
        np.multiply(ndc, self._half_size, out=ndc)
        rounding(ndc, out=ndc)
        np.add(ndc, pad, out=ndc)
        np.clip(ndc, 0.0, self._limit, out=ndc)


class DirtyRect:
    """The scissor box of each frame: this frame's bird rectangle ∪ the last frame's.

    Parameters
    ----------
    bounds : BirdScreenBounds
    size_px : (int, int)
    full_redraw_fraction : float
        Above this fraction of the framebuffer's area, redraw it all.

    Attributes
    ----------
    last_scissor : tuple of 4 int or None
        (x, y, w, h) the last frame redrew, or None (the whole framebuffer).
    """

    def __init__(self, bounds: BirdScreenBounds, size_px: tuple[int, int],
                 full_redraw_fraction: float = FULL_REDRAW_FRACTION):
        self.bounds = bounds
        self._max_area_px = full_redraw_fraction * size_px[0] * size_px[1]
        self._full_rect = np.array([0.0, 0.0, size_px[0], size_px[1]])
        self._empty_rect = np.array([size_px[0], size_px[1], 0.0, 0.0], float)
        self._last, self._current, self._union = self._full_rect.copy(), np.zeros(4), np.zeros(4)
        self._halves = [(self._union[:2], self._last[:2], self._current[:2], np.minimum),
                        (self._union[2:], self._last[2:], self._current[2:], np.maximum)]
        self._fbo = None
        self._valid = False
        self.last_scissor: tuple[int, int, int, int] | None = None

    def invalidate(self) -> None:
        """Redraw the whole framebuffer next frame (camera, LUT or background changed)."""
        self._valid = False

    def for_bird(self, fbo, bones: np.ndarray) -> tuple[int, int, int, int] | None:
        """Scissor box (x, y, w, h) for a frame of the bird posed by ``bones``, or None (all)."""
        if self.bounds.update(bones):
            return self._next(fbo, self.bounds.rect)
        self._next(fbo, self._full_rect)
        self.last_scissor = None
        return None

    def for_blank(self, fbo) -> tuple[int, int, int, int] | None:
        """Scissor box for a background-only frame (where the bird was), or None (all)."""
        return self._next(fbo, self._empty_rect)

    def _next(self, fbo, current: np.ndarray) -> tuple[int, int, int, int] | None:
        """Union of the last rectangle and ``current`` (4,) as a scissor box; remember ``current``."""
        partial = self._valid and fbo is self._fbo
        np.copyto(self._current, current)
        for union, last, now, extreme in self._halves:    # (x0, y0) by min, (x1, y1) by max
            extreme(last, now, out=union)
        np.copyto(self._last, self._current)
        self._fbo, self._valid = fbo, True
        if not partial:
            self.last_scissor = None
            return None
        x0, y0, x1, y1 = self._union.tolist()
        width, height = max(0, int(x1 - x0)), max(0, int(y1 - y0))
        self.last_scissor = None if width * height > self._max_area_px else \
            (int(x0), int(y0), width, height)
        return self.last_scissor
