"""Bone matrices from segment poses: rigid parts follow their segments, legs reach the feet, neck joins body to head."""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings, strategies as st

from controller.render.mesh import rot_y
from controller.render.pigeon_model import (
    BODY_BONE, BONE_COUNT, HEAD_BONE, LEG_FIRST_BONE, NECK_FIRST_BONE, NECK_RINGS,
    PigeonDimensions, build_pigeon_mesh,
)
from controller.render.poses import LocalPart, compose_pose, standing_pose
from controller.render.skeleton import PigeonSkeleton

DIMS = PigeonDimensions()


def _matrix(bones: np.ndarray, b: int) -> np.ndarray:
    """Row-major (4, 4) model matrix of bone ``b`` from the column-major array."""
    return bones[b].astype(float).T


def _apply(M: np.ndarray, p) -> np.ndarray:
    return M[:3, :3] @ np.asarray(p, float) + M[:3, 3]


poses = st.builds(
    lambda x, y, heading, pitch, hx, hz, hyaw, lf, rf, lift: compose_pose(
        (x, y), heading, body_pitch_deg=pitch - 25.0,
        head=LocalPart((hx, 0.0, hz), hyaw, 0.0),
        left_foot=LocalPart((lf, 24.0, 0.0)), right_foot=LocalPart((rf, -24.0, lift), 0.0, 20.0)),
    st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(-180, 180), st.floats(-20, 20),
    st.floats(30, 110), st.floats(40, 100), st.floats(-80, 80), st.floats(-40, 40),
    st.floats(-40, 40), st.floats(0, 30))


@settings(max_examples=60, deadline=None)
@given(poses)
def test_rigid_bones_are_the_segment_poses(pose):
    pos, rot = pose
    bones = PigeonSkeleton().update(pos, rot)
    unpitch = rot_y(-DIMS.body_frame_pitch_deg)
    for bone, seg in ((BODY_BONE, 0), (HEAD_BONE, 1), (LEG_FIRST_BONE + 2, 2),
                      (LEG_FIRST_BONE + 5, 3)):
        M = _matrix(bones, bone)
        expected = rot[seg] @ unpitch if bone == BODY_BONE else rot[seg]
        np.testing.assert_allclose(M[:3, :3], expected, atol=1e-6)
        np.testing.assert_allclose(M[:3, 3], pos[seg], atol=1e-3)
        np.testing.assert_allclose(M[3], [0, 0, 0, 1])


@settings(max_examples=60, deadline=None)
@given(poses)
@example(compose_pose((0.0, 0.0), 0.0, body_pitch_deg=-7.0, head=LocalPart((30.0, 0.0, 40.0), 0.0, 0.0),
                      left_foot=LocalPart((0.0, 24.0, 0.0)),
                      right_foot=LocalPart((37.0, -24.0, 30.0), 0.0, 20.0)))  # a raised foot far forward
def test_legs_run_from_hip_to_ankle_and_the_heel_bends_backwards(pose):
    pos, rot = pose
    bones = PigeonSkeleton().update(pos, rot)
    body = _matrix(bones, BODY_BONE)
    unpitch = rot_y(-DIMS.body_frame_pitch_deg)
    for side, first in ((1.0, LEG_FIRST_BONE), (-1.0, LEG_FIRST_BONE + 3)):
        hip = _apply(body, (DIMS.hip_mm[0], side * DIMS.hip_mm[1], DIMS.hip_mm[2]))
        ankle = _apply(_matrix(bones, first + 2), DIMS.ankle_mm)
        tibia, tarsus = _matrix(bones, first), _matrix(bones, first + 1)
        np.testing.assert_allclose(tibia[:3, 3], hip, atol=1e-3)
        heel = _apply(tibia, (DIMS.tibia_mm, 0, 0))
        np.testing.assert_allclose(tarsus[:3, 3], heel, atol=1e-3)
        np.testing.assert_allclose(_apply(tarsus, (DIMS.tarsus_mm, 0, 0)), ankle, atol=1e-2)
        # heel behind the hip-ankle line: along the body's forward axis with its component along
        # that line removed (tibia and tarsus differ in length, so the heel is not above the
        # line's midpoint, and a steep line would otherwise leak that offset into "forward")
        line = (ankle - hip) / np.linalg.norm(ankle - hip)
        forward = (rot[0] @ unpitch)[:, 0]
        assert (heel - hip) @ (forward - (forward @ line) * line) <= 1e-3
        for M in (tibia, tarsus):                            # y, z orthonormal, x along bone
            R = M[:3, :3]
            np.testing.assert_allclose(R[:, 1:].T @ R[:, 1:], np.eye(2), atol=1e-5)
            assert abs(R[:, 0] @ R[:, 1]) < 1e-4


@settings(max_examples=60, deadline=None)
@given(poses)
def test_neck_rings_join_body_to_head_with_orthonormal_frames(pose):
    pos, rot = pose
    bones = PigeonSkeleton().update(pos, rot)
    first, last = _matrix(bones, NECK_FIRST_BONE), _matrix(bones, NECK_FIRST_BONE + NECK_RINGS - 1)
    np.testing.assert_allclose(first[:3, 3], _apply(_matrix(bones, BODY_BONE), DIMS.neck_base_mm),
                               atol=1e-3)
    np.testing.assert_allclose(last[:3, 3], _apply(_matrix(bones, HEAD_BONE), DIMS.neck_end_mm),
                               atol=1e-3)
    for k in range(NECK_RINGS):
        R = _matrix(bones, NECK_FIRST_BONE + k)[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-5)
        assert np.linalg.det(R) > 0.99


def test_update_reuses_one_array_and_is_float32():
    skeleton = PigeonSkeleton()
    a = skeleton.update(*standing_pose())
    b = skeleton.update(*standing_pose((100.0, 0.0)))
    assert a is b and a.dtype == np.float32 and a.shape == (BONE_COUNT, 4, 4)


def test_standing_bird_has_real_rock_pigeon_size():
    mesh = build_pigeon_mesh()
    bones = PigeonSkeleton().update(*standing_pose())
    M = np.transpose(bones.astype(float), (0, 2, 1))[mesh.bone.astype(int)]
    world = np.einsum("nij,nj->ni", M[:, :3, :3], mesh.positions_mm) + M[:, :3, 3]
    length, width, height = world.max(0) - world.min(0)
    assert 290 <= length <= 370          # rock pigeon: 29-37 cm beak to tail
    assert 170 <= height <= 260 and 70 <= width <= 130
    assert world[:, 2].min() > -2.0      # toes rest on the ground
