"""Hypothesis properties of the arena steering and the interpolation's re-orthonormalisation."""

import math

import numpy as np
from hypothesis import given, strategies as st

from controller.arena import Arena
from controller.config import ArenaConfig
from controller.modes import _orthonormalise_columns

coords = st.floats(-2000, 2000)
headings = st.floats(-math.pi, math.pi)


@given(st.sampled_from(["circle", "rectangle"]), coords, coords, headings)
def test_steering_is_bounded_and_turns_towards_the_centre(shape, x, y, heading):
    arena = Arena(ArenaConfig(shape=shape, radius_mm=600, size_mm=(1200, 800), margin_mm=150,
                              max_turn_deg_per_s=120), fps=120.0)
    turn = arena.steering_rad(x, y, heading)
    assert abs(turn) <= math.radians(120) / 120 + 1e-12
    if arena.depth_mm(x, y) >= 150:
        assert turn == 0.0
    err = math.atan2(-y, -x) - heading
    err = (err + math.pi) % (2 * math.pi) - math.pi
    new_err = (err - turn + math.pi) % (2 * math.pi) - math.pi
    assert abs(new_err) <= abs(err) + 1e-9  # never turns away from the centre


@given(st.lists(st.floats(-1, 1), min_size=36, max_size=36), st.floats(0, 1))
def test_blended_rotations_are_made_orthonormal(values, alpha):
    from controller.kinematics import expmap_to_rotmat
    r = np.array(values[:12]).reshape(4, 3)
    a = expmap_to_rotmat(r)
    b = expmap_to_rotmat(r + 0.05 * np.array(values[12:24]).reshape(4, 3))
    blend = a + alpha * (b - a)
    _orthonormalise_columns(blend, np.zeros(4), np.zeros((4, 3)))
    assert np.allclose(np.einsum("sij,sik->sjk", blend, blend), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(blend), 1.0)
    # close to both ends for small steps
    assert np.abs(blend - a).max() <= np.abs(b - a).max() + 1e-6
