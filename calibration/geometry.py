"""Life-size display geometry: an off-axis (generalised) perspective camera.

The screen is a window into the rig's world frame (docs/ARCHITECTURE.md:
right-handed, z up, millimetres, arena floor at z = 0). This module places the
physical screen in that frame, puts the camera at the bird's eye, and builds
the projection whose frustum passes exactly through the screen's edges
(Kooima's "generalized perspective projection"). Anything drawn at world
position ``p`` then lands on the screen where the ray from the eye through
``p`` crosses it, so a virtual pigeon is life-size wherever it is placed.

Default placement (``screen_yaw_rad = 0``): the world origin is on the floor
directly below the screen centre, in the screen plane; the bird is on the
``-x`` side looking along ``+x``; the screen's right edge is towards ``-y``
(y is left) and its top towards ``+z``. A virtual pigeon at ``x > 0`` stands
behind the glass, at ``x < 0`` in front of it.

All matrices are float32 (4, 4) in the column-vector convention:
``clip = proj @ view @ [x, y, z, 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vpigeon.errors import CalibrationError

__all__ = [
    "DisplayGeometry",
    "camera_matrices",
    "eye_position_mm",
    "frustum_matrix",
    "off_axis_camera",
    "pixels_per_mm",
    "project_to_pixels",
    "screen_axes",
    "screen_corners_mm",
    "screen_plane_to_world_mm",
]


@dataclass(frozen=True)
class DisplayGeometry:
    """What a lab measures with a tape: the screen and the bird's eye.

    Parameters
    ----------
    screen_size_mm : (2,) tuple of float
        Visible image width and height on the glass (mm).
    resolution_px : (2,) tuple of int
        Framebuffer width and height (px).
    viewing_distance_mm : float
        Perpendicular distance from the eye to the screen plane (mm).
    eye_offset_mm : (2,) tuple of float
        Foot of the perpendicular from the eye on the screen, relative to the
        screen centre, in screen axes: right, up (mm).
    screen_center_mm : (3,) tuple of float
        Screen centre in world coordinates (mm); z is its height above the floor.
    screen_yaw_rad : float
        Rotation of the screen about world z (rad); 0 = the bird looks along +x.
    near_mm, far_mm : float
        Clipping distances along the screen normal from the eye (mm).
    """

    screen_size_mm: tuple[float, float]
    resolution_px: tuple[int, int]
    viewing_distance_mm: float
    eye_offset_mm: tuple[float, float] = (0.0, 0.0)
    screen_center_mm: tuple[float, float, float] = (0.0, 0.0, 150.0)
    screen_yaw_rad: float = 0.0
    near_mm: float = 10.0
    far_mm: float = 20000.0

    def __post_init__(self) -> None:
        _check_positive("screen_size_mm", self.screen_size_mm, 2)
        _check_positive("resolution_px", self.resolution_px, 2)
        _check_positive("viewing_distance_mm", (self.viewing_distance_mm,), 1)
        _check_finite("eye_offset_mm", self.eye_offset_mm, 2)
        _check_finite("screen_center_mm", self.screen_center_mm, 3)
        _check_finite("screen_yaw_rad", (self.screen_yaw_rad,), 1)
        if not 0.0 < self.near_mm < self.far_mm:
            raise CalibrationError(
                f"geometry: need 0 < near_mm < far_mm, got near_mm={self.near_mm}, far_mm={self.far_mm}",
                hint="use e.g. near_mm = 10 and far_mm = 20000",
            )

    def to_dict(self) -> dict:
        """Plain-JSON form (lists and floats) for the calibration file."""
        return {
            "screen_size_mm": [float(v) for v in self.screen_size_mm],
            "resolution_px": [int(v) for v in self.resolution_px],
            "viewing_distance_mm": float(self.viewing_distance_mm),
            "eye_offset_mm": [float(v) for v in self.eye_offset_mm],
            "screen_center_mm": [float(v) for v in self.screen_center_mm],
            "screen_yaw_rad": float(self.screen_yaw_rad),
            "near_mm": float(self.near_mm),
            "far_mm": float(self.far_mm),
        }

    @classmethod
    def from_dict(cls, data: dict, where: str = "geometry") -> "DisplayGeometry":
        """Inverse of :meth:`to_dict`; errors name ``where`` and the key."""
        try:
            return cls(
                screen_size_mm=tuple(float(v) for v in data["screen_size_mm"]),
                resolution_px=tuple(int(v) for v in data["resolution_px"]),
                viewing_distance_mm=float(data["viewing_distance_mm"]),
                eye_offset_mm=tuple(float(v) for v in data.get("eye_offset_mm", (0.0, 0.0))),
                screen_center_mm=tuple(float(v) for v in data.get("screen_center_mm", (0.0, 0.0, 150.0))),
                screen_yaw_rad=float(data.get("screen_yaw_rad", 0.0)),
                near_mm=float(data.get("near_mm", 10.0)),
                far_mm=float(data.get("far_mm", 20000.0)),
            )
        except KeyError as exc:
            raise CalibrationError(f"{where}: missing key {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{where}: bad value ({exc})") from None


def _check_positive(name: str, values, n: int) -> None:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise CalibrationError(
            f"geometry.{name} must be {n} positive number(s), got {values!r}",
            hint="measure the screen's visible image with a ruler and give sizes in mm",
        )


def _check_finite(name: str, values, n: int) -> None:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise CalibrationError(f"geometry.{name} must be {n} finite number(s), got {values!r}")


def screen_axes(geom: DisplayGeometry) -> np.ndarray:
    """Unit screen axes in world coordinates.

    Returns
    -------
    axes : (3, 3) float64
        Rows: right ``vr``, up ``vu``, normal ``vn`` (pointing towards the bird).
    """
    c, s = np.cos(geom.screen_yaw_rad), np.sin(geom.screen_yaw_rad)
    right = np.array([s, -c, 0.0])  # Rz(yaw) @ (0, -1, 0)
    up = np.array([0.0, 0.0, 1.0])
    normal = np.cross(right, up)  # Rz(yaw) @ (-1, 0, 0)
    return np.stack([right, up, normal])


def screen_plane_to_world_mm(geom: DisplayGeometry, xy_mm: np.ndarray) -> np.ndarray:
    """Map points on the glass to world coordinates.

    Parameters
    ----------
    xy_mm : (..., 2) array
        Right and up from the screen centre (mm).

    Returns
    -------
    (..., 3) float64 world positions (mm).
    """
    axes = screen_axes(geom)
    xy = np.asarray(xy_mm, dtype=float)
    return np.asarray(geom.screen_center_mm) + xy[..., 0:1] * axes[0] + xy[..., 1:2] * axes[1]


def screen_corners_mm(geom: DisplayGeometry) -> np.ndarray:
    """Lower-left, lower-right and upper-left screen corners.

    Returns
    -------
    (3, 3) float64, rows ``pa``, ``pb``, ``pc`` in world mm.
    """
    half_w, half_h = 0.5 * geom.screen_size_mm[0], 0.5 * geom.screen_size_mm[1]
    corners = np.array([[-half_w, -half_h], [half_w, -half_h], [-half_w, half_h]])
    return screen_plane_to_world_mm(geom, corners)


def eye_position_mm(geom: DisplayGeometry) -> np.ndarray:
    """The bird's eye in world coordinates, (3,) float64 mm."""
    axes = screen_axes(geom)
    on_glass = screen_plane_to_world_mm(geom, np.asarray(geom.eye_offset_mm))
    return on_glass + geom.viewing_distance_mm * axes[2]


def frustum_matrix(left: float, right: float, bottom: float, top: float, near: float, far: float) -> np.ndarray:
    """OpenGL ``glFrustum`` matrix, (4, 4) float64, for extents on the near plane."""
    return frustum_matrix_into(np.zeros((4, 4)), left, right, bottom, top, near, far)


def frustum_matrix_into(proj: np.ndarray, left: float, right: float, bottom: float, top: float,
                        near: float, far: float) -> np.ndarray:
    """Write the ``glFrustum`` matrix into ``proj`` ((4, 4) float64, its zeros kept) and return it.

    Allocation-free, for the per-slot head-tracked camera; :func:`frustum_matrix` allocates.
    """
    proj[0, 0] = 2.0 * near / (right - left)
    proj[0, 2] = (right + left) / (right - left)
    proj[1, 1] = 2.0 * near / (top - bottom)
    proj[1, 2] = (top + bottom) / (top - bottom)
    proj[2, 2] = -(far + near) / (far - near)
    proj[2, 3] = -2.0 * far * near / (far - near)
    proj[3, 2] = -1.0
    return proj


def off_axis_camera(corners_mm: np.ndarray, eye_mm: np.ndarray, near_mm: float, far_mm: float):
    """Generalised perspective projection for a planar screen (Kooima 2008).

    Parameters
    ----------
    corners_mm : (3, 3) array
        Rows: lower-left ``pa``, lower-right ``pb``, upper-left ``pc`` (world mm).
    eye_mm : (3,) array
        Eye position (world mm), on the normal side of the screen.
    near_mm, far_mm : float
        Clipping distances along the screen normal.

    Returns
    -------
    view, proj : (4, 4) float32 each
        ``view`` maps world to an eye frame whose axes are the screen's
        (right, up, normal); ``proj`` is the asymmetric frustum through the
        screen edges.
    """
    pa, pb, pc = (np.asarray(c, dtype=float) for c in corners_mm)
    eye = np.asarray(eye_mm, dtype=float)
    vr = (pb - pa) / np.linalg.norm(pb - pa)
    vu = (pc - pa) / np.linalg.norm(pc - pa)
    vn = np.cross(vr, vu)
    vn /= np.linalg.norm(vn)
    va, vb, vc = pa - eye, pb - eye, pc - eye
    dist = -float(va @ vn)
    if dist <= 0:
        raise CalibrationError(
            f"geometry: the eye is {dist:.1f} mm in front of the screen plane (must be > 0)",
            hint="check viewing_distance_mm and that the eye is on the viewing side",
        )
    scale = near_mm / dist
    proj = frustum_matrix(
        (vr @ va) * scale, (vr @ vb) * scale, (vu @ va) * scale, (vu @ vc) * scale, near_mm, far_mm
    )
    view = np.eye(4)
    view[:3, :3] = np.stack([vr, vu, vn])
    view[:3, 3] = -view[:3, :3] @ eye
    return view.astype(np.float32), proj.astype(np.float32)


def camera_matrices(geom: DisplayGeometry):
    """``(view, proj)``, (4, 4) float32 each, for ``RenderTarget.set_camera``."""
    return off_axis_camera(screen_corners_mm(geom), eye_position_mm(geom), geom.near_mm, geom.far_mm)


def project_to_pixels(points_mm: np.ndarray, view: np.ndarray, proj: np.ndarray, resolution_px) -> np.ndarray:
    """Where world points land in the framebuffer.

    Parameters
    ----------
    points_mm : (..., 3) array
        World positions (mm), in front of the eye.
    view, proj : (4, 4) arrays
        Camera matrices (column-vector convention).
    resolution_px : (2,) width, height

    Returns
    -------
    (..., 2) float64 pixel coordinates: x from the left edge, y from the top
    edge (the row order of ``RenderTarget.read_pixels``); pixel ``i`` covers
    ``[i, i + 1)``.
    """
    pts = np.asarray(points_mm, dtype=float)
    homog = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1)
    clip = homog @ (np.asarray(proj, dtype=float) @ np.asarray(view, dtype=float)).T
    ndc = clip[..., :2] / clip[..., 3:4]
    width, height = resolution_px
    return np.stack([(ndc[..., 0] + 1.0) * 0.5 * width, (1.0 - ndc[..., 1]) * 0.5 * height], axis=-1)


def pixels_per_mm(geom: DisplayGeometry) -> np.ndarray:
    """Horizontal and vertical pixel density on the glass, (2,) float64 px/mm."""
    return np.asarray(geom.resolution_px, dtype=float) / np.asarray(geom.screen_size_mm, dtype=float)
