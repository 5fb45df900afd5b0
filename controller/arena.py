"""Keeping the bird inside the arena: steer-back, with a hard wall as a last resort.

The model is body-centred (its frames do not know where the bird is), so the
arena acts after the model, on the copy of the frame that the body
integrator consumes; the model's own history is never altered.

- **Steer-back**: within ``margin_mm`` of the wall, a heading change towards
  the arena centre is added to the frame's heading change (col 3). Its size
  grows linearly from 0 at the margin to ``max_turn_deg_per_s / fps`` per
  frame at the wall, and never exceeds the heading error, so the bird turns
  back smoothly and keeps walking.
- **Hard wall**: if the body still ends up outside (a fast straight run), the
  integrator is restarted at the nearest point inside the wall with the same
  heading (the bird slides along the wall for that frame). This is rare and
  allocates a small ``StartPose``.
"""

from __future__ import annotations

import math

import numpy as np

from controller.kinematics import BodyIntegrator, StartPose


class Arena:
    """A circular or rectangular arena in the world ground plane (mm).

    Parameters
    ----------
    cfg : controller.config.ArenaConfig
    fps : float
        Model frame rate (frames/s), for the turn rate per frame.
    """

    def __init__(self, cfg, fps: float):
        self.shape = cfg.shape
        self.cx, self.cy = cfg.center_mm
        self.radius_mm = cfg.radius_mm
        self.half_x_mm, self.half_y_mm = cfg.size_mm[0] / 2, cfg.size_mm[1] / 2
        self.margin_mm = max(cfg.margin_mm, 1e-6)
        self.max_turn_rad = math.radians(cfg.max_turn_deg_per_s) / fps
        self.wall_hits = 0

    def depth_mm(self, x_mm: float, y_mm: float) -> float:
        """Distance inside the wall (negative outside)."""
        dx, dy = x_mm - self.cx, y_mm - self.cy
        if self.shape == "circle":
            return self.radius_mm - math.hypot(dx, dy)
        return min(self.half_x_mm - abs(dx), self.half_y_mm - abs(dy))

    def steering_rad(self, x_mm: float, y_mm: float, heading_rad: float) -> float:
        """Heading change (rad) to add this frame at body position (x, y)."""
        depth = self.depth_mm(x_mm, y_mm)
        if depth >= self.margin_mm:
            return 0.0
        err = math.atan2(self.cy - y_mm, self.cx - x_mm) - heading_rad
        err = (err + math.pi) % (2 * math.pi) - math.pi
        limit = self.max_turn_rad * min(1.0, (self.margin_mm - depth) / self.margin_mm)
        return max(-limit, min(limit, err))

    def enforce_wall(self, integrator: BodyIntegrator, pos_mm: np.ndarray) -> bool:
        """Restart ``integrator`` inside the wall if the body is outside; shift ``pos_mm`` (4, 3)."""
        x, y = float(pos_mm[0, 0]), float(pos_mm[0, 1])
        if self.depth_mm(x, y) >= 0:
            return False
        dx, dy = x - self.cx, y - self.cy
        if self.shape == "circle":
            scale = self.radius_mm / math.hypot(dx, dy)
            nx, ny = self.cx + dx * scale, self.cy + dy * scale
        else:
            nx = self.cx + max(-self.half_x_mm, min(self.half_x_mm, dx))
            ny = self.cy + max(-self.half_y_mm, min(self.half_y_mm, dy))
        pos_mm[:, 0] += nx - x
        pos_mm[:, 1] += ny - y
        integrator.reset(StartPose(np.array([nx, ny]), integrator.heading_rad))
        self.wall_hits += 1
        return True
