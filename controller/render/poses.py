"""Reference segment poses of a rock pigeon: standing, mid-step, head turned.

Used by the golden-image tests, the render benchmark and anything that needs
a plausible static bird (e.g. a ``hold`` pose). World frame z up, mm; segment
order body, head, left_foot, right_foot; poses as ``pos_mm`` (4, 3) and
``rot`` (4, 3, 3) float32 (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.render.mesh import rot_y, rot_z


@dataclass(frozen=True)
class LocalPart:
    """A head or foot placed relative to the bird's heading frame.

    ``offset_mm`` (3,) is forward, left, up from the body's ground point
    (feet) or from the body centre (head); the part turns ``yaw_deg`` about z,
    then ``pitch_deg`` about its own y (negative = nose up).
    """

    offset_mm: tuple
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0


STANDING_HEAD = LocalPart((70.0, 0.0, 84.0), 0.0, 4.0)
STANDING_LEFT = LocalPart((4.0, 24.0, 0.0), 8.0)
STANDING_RIGHT = LocalPart((4.0, -24.0, 0.0), -8.0)
BODY_HEIGHT_MM = 92.0


BODY_FRAME_PITCH_DEG = -25.0   # the body segment frame is pitched nose-up (model_export.synth)


def compose_pose(xy_mm=(0.0, 0.0), heading_deg: float = 0.0, body_z_mm: float = BODY_HEIGHT_MM,
                 body_pitch_deg: float = BODY_FRAME_PITCH_DEG, head: LocalPart = STANDING_HEAD,
                 left_foot: LocalPart = STANDING_LEFT, right_foot: LocalPart = STANDING_RIGHT):
    """World segment poses from a body placement and parts in the heading frame.

    Returns
    -------
    pos_mm : ndarray of shape (4, 3) float32
    rot : ndarray of shape (4, 3, 3) float32
    """
    heading = rot_z(heading_deg)
    ground = np.array([xy_mm[0], xy_mm[1], 0.0])
    body_pos = ground + np.array([0.0, 0.0, body_z_mm])
    pos = [body_pos]
    rot = [heading @ rot_y(body_pitch_deg)]
    for part, origin in ((head, body_pos), (left_foot, ground), (right_foot, ground)):
        pos.append(origin + heading @ np.asarray(part.offset_mm, float))
        rot.append(heading @ rot_z(part.yaw_deg) @ rot_y(part.pitch_deg))
    return np.array(pos, np.float32), np.array(rot, np.float32)


def standing_pose(xy_mm=(0.0, 0.0), heading_deg: float = 0.0):
    """A bird standing still, head level: (pos_mm (4, 3), rot (4, 3, 3)) float32."""
    return compose_pose(xy_mm, heading_deg)


def mid_step_pose(xy_mm=(0.0, 0.0), heading_deg: float = 0.0):
    """Mid-stride: left foot planted behind, right foot swinging forward and up, head thrust forward."""
    return compose_pose(
        xy_mm, heading_deg, body_z_mm=BODY_HEIGHT_MM + 3.0,
        body_pitch_deg=BODY_FRAME_PITCH_DEG + 3.0,
        head=LocalPart((92.0, 0.0, 72.0), 0.0, 10.0),
        left_foot=LocalPart((-22.0, 22.0, 0.0), 6.0),
        right_foot=LocalPart((34.0, -20.0, 20.0), -6.0, 25.0),
    )


def head_turned_pose(xy_mm=(0.0, 0.0), heading_deg: float = 0.0):
    """Standing, head turned 50° to the left and tipped down a little."""
    return compose_pose(xy_mm, heading_deg,
                        head=LocalPart((64.0, 10.0, 82.0), 50.0, 12.0))


REFERENCE_POSES = {
    "standing": standing_pose,
    "mid_step": mid_step_pose,
    "head_turned": head_turned_pose,
}
