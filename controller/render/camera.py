"""Camera matrices: column-vector convention, OpenGL clip space, mm.

A world point ``p`` (mm, z up) reaches clip space as
``clip = proj @ view @ [px, py, pz, 1]`` (4×4 float32 each, column vectors,
row-major numpy arrays as written on paper). ``view`` maps world mm to eye
coordinates with the camera looking down its -z axis; ``proj`` maps eye
coordinates to clip space (OpenGL depth range -1..1). The calibration's
off-axis projection reaches the renderer in the same convention through
``RenderTarget.set_camera``.

The **default camera** is used until calibration sets one: a perspective
side view of the arena origin from a live pigeon's eye height
(``EYE_HEIGHT_MM``), 800 mm away, so a bird walking along +x crosses the
screen left to right.
"""

from __future__ import annotations

import math

import numpy as np

EYE_HEIGHT_MM = 170.0       # a standing rock pigeon's eye height above the floor
DEFAULT_DISTANCE_MM = 800.0
DEFAULT_FOV_Y_DEG = 36.0
DEFAULT_LOOK_AT_MM = (0.0, 0.0, 110.0)


def look_at(eye_mm, target_mm, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """View matrix (4, 4) float32 of a camera at ``eye_mm`` (3,) looking at ``target_mm`` (3,)."""
    eye = np.asarray(eye_mm, float)
    forward = np.asarray(target_mm, float) - eye
    forward /= np.linalg.norm(forward)
    side = np.cross(forward, np.asarray(up, float))
    side /= np.linalg.norm(side)
    true_up = np.cross(side, forward)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = side, true_up, -forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view.astype(np.float32)


def perspective(fov_y_deg: float, aspect: float, near_mm: float = 20.0,
                far_mm: float = 20000.0) -> np.ndarray:
    """OpenGL perspective projection (4, 4) float32; ``aspect`` = width / height."""
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2.0)
    proj = np.zeros((4, 4))
    proj[0, 0] = f / aspect
    proj[1, 1] = f
    proj[2, 2] = (far_mm + near_mm) / (near_mm - far_mm)
    proj[2, 3] = 2.0 * far_mm * near_mm / (near_mm - far_mm)
    proj[3, 2] = -1.0
    return proj.astype(np.float32)


def orbit_camera(target_mm, distance_mm: float, azimuth_deg: float, elevation_deg: float,
                 size_px: tuple[int, int], fov_y_deg: float = DEFAULT_FOV_Y_DEG):
    """(view, proj) of a camera ``distance_mm`` from ``target_mm`` (3,).

    ``azimuth_deg`` is measured in the ground plane from +x towards +y (so
    -90 looks at the bird's left flank from the -y side); ``elevation_deg``
    lifts the camera above the target's height.
    """
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    offset = distance_mm * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                                     math.sin(el)])
    target = np.asarray(target_mm, float)
    return look_at(target + offset, target), perspective(fov_y_deg, size_px[0] / size_px[1])


def default_camera(size_px: tuple[int, int]):
    """(view, proj) of the default side view (see module docstring)."""
    target = np.asarray(DEFAULT_LOOK_AT_MM, float)
    eye = np.array([0.0, -DEFAULT_DISTANCE_MM, EYE_HEIGHT_MM])
    return look_at(eye, target), perspective(DEFAULT_FOV_Y_DEG, size_px[0] / size_px[1])


def camera_position_mm(view: np.ndarray) -> np.ndarray:
    """Eye position (3,) in world mm of a rigid view matrix (4, 4)."""
    view = np.asarray(view, float)
    return -view[:3, :3].T @ view[:3, 3]


class FollowCamera:
    """A side-on camera that keeps a walking bird in view (previews, not the rig).

    The look-at point follows the body's ground-plane position through an
    exponential smoother (time constant ``lag_s``), so the bird drifts in the
    frame instead of the world jerking with every step.
    """

    def __init__(self, size_px: tuple[int, int], fps: float, distance_mm: float = 650.0,
                 azimuth_deg: float = -70.0, elevation_deg: float = 12.0, lag_s: float = 0.5):
        self.size_px = size_px
        self.distance_mm = distance_mm
        self.azimuth_deg = azimuth_deg
        self.elevation_deg = elevation_deg
        self._alpha = 1.0 - math.exp(-1.0 / (max(lag_s, 1e-6) * fps))
        self._target: np.ndarray | None = None

    def update(self, body_pos_mm: np.ndarray):
        """Advance one frame towards ``body_pos_mm`` (3,); return (view, proj)."""
        goal = np.array([body_pos_mm[0], body_pos_mm[1], DEFAULT_LOOK_AT_MM[2]], float)
        if self._target is None:
            self._target = goal
        else:
            self._target += self._alpha * (goal - self._target)
        return orbit_camera(self._target, self.distance_mm, self.azimuth_deg,
                            self.elevation_deg, self.size_px)
