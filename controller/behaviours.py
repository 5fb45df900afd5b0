"""Behaviours: how the virtual bird steers relative to the live bird (closed-loop mode).

The CRBM keeps generating the gait; a behaviour only steers the body, as the
arena steer-back does (:mod:`controller.arena`): per model frame it returns a
heading change to add to the frame's own (col 3), a scale for the ground-plane
displacement (cols 0-1, the gait's speed) and whether the bird freezes (holds
its posture: no model frame is consumed, so the gait resumes exactly where it
stopped). It acts on the copy of the frame the body integrator consumes; the
model's history is never altered.

Each behaviour is data (``[[behaviour]]`` in the rig config,
:class:`controller.config.BehaviourConfig`); its ``kind`` picks the rule:

- ``orient``: turn towards the live bird (``away = true``: away from it), at
  ``speed_scale`` of the gait's speed (0: on the spot);
- ``approach``: turn towards it and walk while further than ``distance_mm``;
  the speed scale is ``speed_gain_per_mm`` x the distance error, at most
  ``max_speed_scale``, and falls to 0 as the heading error reaches 90 deg (turn
  first, then walk): it settles at the preferred distance;
- ``follow``: approach a point ``distance_mm`` behind the live bird (along its heading);
- ``avoid``: when the live bird comes closer than ``threshold_mm``, ``react``:
  ``freeze`` or ``retreat`` (turn away and walk at ``retreat_speed_scale``) until
  it is ``hysteresis_mm`` further than the threshold again; otherwise the plain gait.

Turning is PI control of the heading: a heading error ``e`` (rad) gives
``turn_gain_per_s * e / fps + I`` per frame, where ``I`` integrates
``turn_integral_per_s2 * e / fps**2`` (only while the turn is not limited), never
more than ``max_turn_deg_per_s / fps`` nor more than the error. The integral
cancels the gait's own steady turning (the generated pigeon circles at tens of
degrees per second on its own), so the heading error settles to zero for a
still target and for one that moves around at a steady angular rate.
Everything is Python float arithmetic on the logged inputs, so replay
reproduces every output bit for bit.
"""

from __future__ import annotations

import math

from controller.config import BehaviourConfig

#: the output of a frame without steering: (turn_rad, speed_scale, freeze)
NO_STEER = (0.0, 1.0, False)


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


class Behaviour:
    """The base: turning towards a bearing.

    Parameters
    ----------
    cfg : BehaviourConfig
    index : int
        Its position in the rig config (logged per frame).
    fps : float
        Model frame rate (frames/s).
    """

    def __init__(self, cfg: BehaviourConfig, index: int, fps: float):
        self.cfg, self.name, self.index = cfg, cfg.name, int(index)
        self.gain_per_frame = cfg.turn_gain_per_s / fps
        self.integral_per_frame2 = cfg.turn_integral_per_s2 / (fps * fps)
        self.max_turn_rad = math.radians(cfg.max_turn_deg_per_s) / fps
        self.integral_rad = 0.0

    def reset(self) -> None:
        """Forget any state (at each switch into closed-loop mode)."""
        self.integral_rad = 0.0

    def steer(self, x_mm: float, y_mm: float, heading_rad: float, live_x_mm: float, live_y_mm: float,
              live_heading_rad: float) -> tuple[float, float, bool]:
        """(turn_rad, speed_scale, freeze) for the next model frame of a bird at (x, y, heading)."""
        raise NotImplementedError

    def turn_to(self, bearing_rad: float, heading_rad: float) -> tuple[float, float]:
        """(turn_rad for this frame, heading error in rad) towards ``bearing_rad``."""
        err = _wrap(bearing_rad - heading_rad)
        limit = min(self.max_turn_rad, abs(err))
        turn = self.gain_per_frame * err + self.integral_rad
        if -self.max_turn_rad < turn < self.max_turn_rad:  # conditional integration: no wind-up
            self.integral_rad += self.integral_per_frame2 * err
        return max(-limit, min(limit, turn)), err


class Orient(Behaviour):
    def steer(self, x_mm, y_mm, heading_rad, live_x_mm, live_y_mm, live_heading_rad):
        bearing = math.atan2(live_y_mm - y_mm, live_x_mm - x_mm) + (math.pi if self.cfg.away else 0.0)
        turn, _ = self.turn_to(bearing, heading_rad)
        return turn, self.cfg.speed_scale, False


class Approach(Behaviour):
    def steer(self, x_mm, y_mm, heading_rad, live_x_mm, live_y_mm, live_heading_rad):
        return self.walk_to(x_mm, y_mm, heading_rad, live_x_mm, live_y_mm, self.cfg.distance_mm)

    def walk_to(self, x_mm, y_mm, heading_rad, gx_mm, gy_mm, stop_mm):
        """Turn towards (gx, gy) and walk while further than ``stop_mm`` from it."""
        dx, dy = gx_mm - x_mm, gy_mm - y_mm
        turn, err = self.turn_to(math.atan2(dy, dx), heading_rad)
        c = self.cfg
        speed = min(c.max_speed_scale, max(0.0, c.speed_gain_per_mm * (math.hypot(dx, dy) - stop_mm)))
        return turn, speed * max(0.0, math.cos(err)), False


class Follow(Approach):
    def steer(self, x_mm, y_mm, heading_rad, live_x_mm, live_y_mm, live_heading_rad):
        d = self.cfg.distance_mm
        gx = live_x_mm - d * math.cos(live_heading_rad)
        gy = live_y_mm - d * math.sin(live_heading_rad)
        return self.walk_to(x_mm, y_mm, heading_rad, gx, gy, 0.0)


class Avoid(Behaviour):
    def __init__(self, cfg: BehaviourConfig, index: int, fps: float):
        super().__init__(cfg, index, fps)
        self.active = False

    def reset(self) -> None:
        super().reset()
        self.active = False

    def steer(self, x_mm, y_mm, heading_rad, live_x_mm, live_y_mm, live_heading_rad):
        c = self.cfg
        d = math.hypot(live_x_mm - x_mm, live_y_mm - y_mm)
        if self.active:
            self.active = d <= c.threshold_mm + c.hysteresis_mm
        else:
            self.active = d < c.threshold_mm
        if not self.active:
            return NO_STEER
        if c.react == "freeze":
            return 0.0, 0.0, True
        turn, err = self.turn_to(math.atan2(y_mm - live_y_mm, x_mm - live_x_mm), heading_rad)
        return turn, c.retreat_speed_scale * max(0.0, math.cos(err)), False


#: behaviour kind -> its class (the kinds of :data:`controller.config.BEHAVIOUR_KEYS`)
KINDS = {"orient": Orient, "approach": Approach, "follow": Follow, "avoid": Avoid}


def make_behaviours(configs, fps: float) -> tuple[Behaviour, ...]:
    """One :class:`Behaviour` per config, indexed as in the rig config."""
    return tuple(KINDS[c.kind](c, i, fps) for i, c in enumerate(configs))
