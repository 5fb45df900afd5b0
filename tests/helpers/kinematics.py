"""Random world poses for the representation and mirror tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from controller import kinematics as K


def random_world(seed: int, T: int, tilt_scale: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A random walk of the four segments: positions (T, 4, 3) mm and rotations (T, 4, 3, 3).

    The body's rotation is a heading about z times a tilt with a horizontal axis
    (std ``tilt_scale`` rad), as the representation requires; the others are random.
    """
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 5, (T, 4, 3)), axis=0)
    heading = np.cumsum(rng.normal(0, 0.3, T))
    tilt = np.zeros((T, 3))
    tilt[:, :2] = rng.normal(0, tilt_scale, (T, 2))
    rot = np.empty((T, 4, 3, 3))
    rot[:, 0] = K.rotz(heading) @ K.expmap_to_rotmat(tilt)
    rot[:, 1:] = Rotation.random(T * 3, random_state=seed).as_matrix().reshape(T, 3, 3, 3)
    return pos, rot
