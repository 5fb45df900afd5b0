"""Checking each sample before it is published: bad poses are rejected and counted, never passed on.

:class:`SampleScreen` runs in the tracker process on every sample, in arrival
order. A sample is rejected (and counted in the buffer header,
:data:`controller.tracking.buffer.COUNTERS`) when

- it has the wrong number of values (``rejected_shape``),
- any value is NaN or infinite, or the quaternion has no length (``rejected_nan``),
- its device time is not after the last accepted one: a clock that went
  backwards, or a repeated sample (``rejected_backwards``),
- its position is further from the last accepted position than
  ``max_speed_mm_s`` allows for the time between them, plus
  ``jump_floor_mm`` of noise (``rejected_jump``): a marker swap or a
  mislabelled rigid body. The allowance grows with the time since the last
  accepted sample, so a bird that really moved while it was occluded is
  accepted again once the allowance covers the distance.

Accepted samples are converted to mm, their quaternion to (w, x, y, z) and
unit length, and mapped to the world frame by the tracking calibration.
"""

from __future__ import annotations

import math

import numpy as np

from controller.tracking.poses import RigidTransform
from controller.tracking.source import CHANNELS, RawSample

_UNIT_SCALE = {"mm": 1.0, "m": 1000.0}


class SampleScreen:
    """Per-sample checks and the mocap -> world mapping.

    Parameters
    ----------
    transform : RigidTransform
        Mocap frame -> world frame (the calibration's ``tracking`` section).
    units : {"mm", "m"}
        Units of the stream's positions.
    quaternion : {"wxyz", "xyzw"}
        Order of the stream's quaternion.
    max_speed_mm_s, jump_floor_mm : float
        The jump test (see the module docstring).
    """

    def __init__(self, transform: RigidTransform, units: str = "mm", quaternion: str = "wxyz",
                 max_speed_mm_s: float = 3000.0, jump_floor_mm: float = 30.0):
        self.transform = transform
        self.scale = _UNIT_SCALE[units]
        self.quat_order = (0, 1, 2, 3) if quaternion == "wxyz" else (3, 0, 1, 2)
        self.max_speed_mm_per_ns = max_speed_mm_s * 1e-9
        self.jump_floor_mm = jump_floor_mm
        self.last_device_ns = None
        self.last_pos_mm = np.zeros(3)
        self._mocap = np.zeros(7)
        self.world = np.zeros(7)

    def check(self, sample: RawSample) -> str | None:
        """None when ``sample`` is accepted (its world pose is then in :attr:`world`), else the counter."""
        values = sample.values
        if values is None or values.shape != (CHANNELS,):
            return "rejected_shape"
        if not np.all(np.isfinite(values)):
            return "rejected_nan"
        mocap = self._mocap
        mocap[:3] = values[:3] * self.scale
        q = values[3:][list(self.quat_order)]
        norm = math.sqrt(float(q @ q))
        if norm < 1e-6:
            return "rejected_nan"
        mocap[3:] = q / norm
        if self.last_device_ns is not None:
            dt_ns = sample.device_ns - self.last_device_ns
            if dt_ns <= 0:
                return "rejected_backwards"
            self.transform.apply(mocap, self.world)
            step = float(np.linalg.norm(self.world[:3] - self.last_pos_mm))
            if step > self.jump_floor_mm + self.max_speed_mm_per_ns * dt_ns:
                return "rejected_jump"
        else:
            self.transform.apply(mocap, self.world)
        self.last_device_ns = sample.device_ns
        self.last_pos_mm[:] = self.world[:3]
        return None
