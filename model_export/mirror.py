"""Left-right mirror image of a recording, for training augmentation.

A short recording turns more one way than the other (the default bundle's
14,400 training frames turn left at +4.8 deg/s on average, and the bird
trained on them drifts left at +5 to +7 deg/s in every seed). Training on
the recording together with its mirror image gives data with no net turn,
so a side preference of the model is not one it learned from the data.

The mirror is the reflection ``M = diag(1, -1, 1)`` of the world through the
body's sagittal plane, with the feet swapped. On the 24-dof representation
(:mod:`controller.kinematics`) it is exact and linear:

- a position or displacement ``p`` becomes ``M p`` (lateral component negated);
- a rotation ``R`` becomes ``M R M``, whose exponential map is ``-M r``
  (``(-rx, ry, -rz)``; a reflection flips the sense of rotation);
- the heading change becomes its negative, the tilt ``(rx, ry)`` becomes
  ``(-rx, ry)``;
- the left foot's six columns become the right foot's and vice versa.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from controller.kinematics import N_DOF, N_SEGMENTS, SEGMENTS
from model_export.container import MocapData

#: the reflection through the body's sagittal (x-z) plane
REFLECTION = np.diag([1.0, -1.0, 1.0])
#: segment order after the swap of the feet (indices into SEGMENTS)
_SWAPPED = tuple(SEGMENTS.index(name) for name in ("body", "head", "right_foot", "left_foot"))
_DOF = N_DOF // N_SEGMENTS  # columns per segment


def _column_order() -> np.ndarray:
    """Column permutation (24,) that swaps the feet's blocks of six."""
    return np.concatenate([np.arange(_DOF * k, _DOF * (k + 1)) for k in _SWAPPED])


def _column_signs() -> np.ndarray:
    """Sign (24,) of each representation column under the reflection."""
    signs = np.ones(N_DOF)
    signs[1] = -1.0  # lateral displacement
    signs[3] = -1.0  # heading change
    signs[4] = -1.0  # tilt about the forward axis
    for k in range(1, len(SEGMENTS)):
        col = _DOF * k
        signs[col + 1] = -1.0          # lateral offset in the body frame
        signs[col + 3] = -1.0          # exp map x
        signs[col + 5] = -1.0          # exp map z
    return signs


_COLUMN_ORDER = _column_order()
_COLUMN_SIGNS = _column_signs()


def mirror_frames(frames: np.ndarray) -> np.ndarray:
    """Mirror image of representation frames.

    Parameters
    ----------
    frames : ndarray of shape (T, 24)
        Un-normalised frames, mm and rad.

    Returns
    -------
    mirrored : ndarray of shape (T, 24)
    """
    return np.asarray(frames, dtype=float)[:, _COLUMN_ORDER] * _COLUMN_SIGNS


def mirror_world(pos_mm: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mirror image of world segment poses, feet swapped.

    Parameters
    ----------
    pos_mm : ndarray of shape (T, 4, 3)
    rot : ndarray of shape (T, 4, 3, 3)

    Returns
    -------
    pos_mm, rot : ndarray of shapes (T, 4, 3) and (T, 4, 3, 3)
    """
    order = list(_SWAPPED)
    pos = np.asarray(pos_mm, float)[:, order] @ REFLECTION
    mirrored_rot = REFLECTION @ np.asarray(rot, float)[:, order] @ REFLECTION
    return pos, mirrored_rot


def mirror_data(data: MocapData) -> MocapData:
    """The mirror image of a whole container (frames, mask, start poses, world poses).

    Parameters
    ----------
    data : MocapData

    Returns
    -------
    MocapData
        Same sequences and frame rate; ``source`` is ``"mirror:" + data.source``.
    """
    starts = np.asarray(data.start_poses, float) * np.array([1.0, -1.0, -1.0])
    world = {}
    if data.world_pos_mm is not None and data.world_rot is not None:
        world["world_pos_mm"], world["world_rot"] = mirror_world(data.world_pos_mm, data.world_rot)
    return replace(data, frames=mirror_frames(data.frames), mask=data.mask[:, _COLUMN_ORDER],
                   start_poses=starts, source=f"mirror:{data.source}", **world)
