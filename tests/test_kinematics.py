"""Exp maps, the 24-dof representation and the rig's integrator."""

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from controller import kinematics as K
from helpers.kinematics import random_world

finite = st.floats(-1.0, 1.0, allow_nan=False)
unit_vectors = st.tuples(finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 0.1).map(
    lambda v: np.array(v) / np.linalg.norm(v))


@given(axis=unit_vectors, angle=st.floats(0.0, 1e-3))
def test_expmap_near_zero_matches_scipy(axis, angle):
    r = axis * angle
    R = K.expmap_to_rotmat(r)
    assert np.all(np.isfinite(R))
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(K.rotmat_to_expmap(R), r, atol=1e-12)


@given(axis=unit_vectors, delta=st.floats(0.0, 1e-3))
def test_expmap_near_pi_round_trip(axis, delta):
    r = axis * (np.pi - delta)
    R = K.expmap_to_rotmat(r)
    back = K.rotmat_to_expmap(R)
    assert np.linalg.norm(back) <= np.pi + 1e-12
    np.testing.assert_allclose(K.expmap_to_rotmat(back), R, atol=1e-9)
    if delta > 1e-6:
        np.testing.assert_allclose(back, r, atol=1e-6)


def test_expmap_exactly_zero_is_identity_and_smooth():
    assert np.array_equal(K.expmap_to_rotmat(np.zeros(3)), np.eye(3))
    # the small-angle series and the closed form agree across the switch
    for eps in (0.99e-4, 1.01e-4):
        r = np.array([eps, 0.0, 0.0])
        np.testing.assert_allclose(K.expmap_to_rotmat(r), Rotation.from_rotvec(r).as_matrix(), atol=1e-15)


def test_unwrap_removes_jump_at_pi():
    angles = np.linspace(np.pi - 0.2, np.pi + 0.2, 41)
    axis = np.array([0.0, 0.6, 0.8])
    wrapped = K.rotmat_to_expmap(Rotation.from_rotvec(angles[:, None] * axis).as_matrix())
    assert np.max(np.linalg.norm(np.diff(wrapped, axis=0), axis=1)) > 6.0  # the jump is there
    unwrapped = K.unwrap_expmaps(wrapped)
    np.testing.assert_allclose(unwrapped, angles[:, None] * axis, atol=1e-9)
    np.testing.assert_allclose(K.expmap_to_rotmat(unwrapped), K.expmap_to_rotmat(wrapped), atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), T=st.integers(1, 50))
def test_representation_round_trip(seed, T):
    pos, rot = random_world(seed, T)
    frames, start = K.world_to_representation(pos, rot)
    assert frames.shape == (T, 24)
    assert np.all(frames[0, [0, 1, 3]] == 0)
    assert np.all(np.abs(frames[:, 3]) <= np.pi)
    for k in range(4):
        assert np.all(np.linalg.norm(frames[:, 6 * k + 3:6 * k + 6], axis=1) <= np.pi + 1e-12) or k == 0
    pos2, rot2 = K.representation_to_world(frames, start)
    np.testing.assert_allclose(pos2, pos, atol=1e-8)
    np.testing.assert_allclose(rot2, rot, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(frames=arrays(np.float64, (20, 24), elements=st.floats(-1.0, 1.0)),
       x=st.floats(-1e3, 1e3), h=st.floats(-3.0, 3.0))
def test_representation_inverse_then_forward(frames, x, h):
    frames = frames.copy()
    frames[0, [0, 1, 3]] = 0.0
    pos, rot = K.representation_to_world(frames, K.StartPose(np.array([x, -x]), h))
    again, start = K.world_to_representation(pos, rot)
    np.testing.assert_allclose(again, frames, atol=1e-8)
    assert start.heading_rad == pytest.approx(K.wrap_angle(h), abs=1e-12)


def test_body_is_invariant_to_ground_plane_motion():
    pos, rot = random_world(3, 30)
    frames, _ = K.world_to_representation(pos, rot)
    turn = K.rotz(np.array(0.7))
    moved_pos = pos @ turn.T + np.array([100.0, -50.0, 0.0])
    moved_rot = turn @ rot
    moved, start = K.world_to_representation(moved_pos, moved_rot)
    np.testing.assert_allclose(moved, frames, atol=1e-9)
    np.testing.assert_allclose(start.xy_mm, moved_pos[0, 0, :2])


def test_integrator_matches_batch_inverse_and_does_not_allocate():
    pos, rot = random_world(5, 200)
    frames, start = K.world_to_representation(pos, rot)
    integ = K.BodyIntegrator(start)
    out_pos = np.zeros((4, 3))
    out_rot = np.zeros((4, 3, 3))
    for t in range(100):
        integ.step(frames[t], out_pos, out_rot)
        np.testing.assert_allclose(out_pos, pos[t], atol=1e-8)
        np.testing.assert_allclose(out_rot, rot[t], atol=1e-9)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for t in range(100, 200):
        integ.step(frames[t], out_pos, out_rot)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 2048, grown
    integ.reset(start)
    integ.step(frames[0], out_pos, out_rot)
    np.testing.assert_allclose(out_pos, pos[0], atol=1e-8)


def test_integrator_accepts_float32_buffers():
    pos, rot = random_world(8, 5)
    frames, start = K.world_to_representation(pos, rot)
    integ = K.BodyIntegrator(start)
    out_pos = np.zeros((4, 3), np.float32)
    out_rot = np.zeros((4, 3, 3), np.float32)
    for t in range(5):
        integ.step(frames[t].astype(np.float32), out_pos, out_rot)
    np.testing.assert_allclose(out_pos, pos[4], atol=0.05)


def test_bad_shapes_raise():
    with pytest.raises(ValueError):
        K.world_to_representation(np.zeros((3, 4)), np.zeros((3, 4, 3, 3)))
    with pytest.raises(ValueError):
        K.representation_to_world(np.zeros((3, 23)), K.StartPose(np.zeros(2), 0.0))


@given(r=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
       scale=st.sampled_from([1.0, 1e-3, 1e-5, 1e-9, 0.0]))
def test_scalar_expmap_matches_vectorised(r, scale):
    v = np.array(r) * scale
    np.testing.assert_allclose(np.array(K.expmap_to_rotmat_tuple(*v)).reshape(3, 3), K.expmap_to_rotmat(v), atol=1e-14)
