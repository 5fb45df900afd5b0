"""Resampling: linear translations, slerp rotations, per sequence."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from model_export.io import from_world_poses
from model_export.resample import fill_gaps, resample
from vpigeon.errors import DataFormatError


def _world(seed, T):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 3, (T, 4, 3)), axis=0) + np.array([0, 0, 100.0])
    rot = Rotation.random(T * 4, random_state=seed).as_matrix().reshape(T, 4, 3, 3)
    # keep neighbouring rotations close so interpolation is well defined
    rot = (Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (T * 4, 3)), axis=0)) * Rotation.from_matrix(rot[:1].repeat(T, 0).reshape(-1, 3, 3))).as_matrix().reshape(T, 4, 3, 3)
    return pos, rot


def _data(seed, T, fps, starts=(0,)):
    pos, rot = _world(seed, T)
    return from_world_poses(pos, rot, np.ones((T, 4), bool), fps, np.array(starts), f"test{seed}",
                            phase=(np.arange(T) % 7 < 3).astype(np.int8))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), T=st.integers(2, 60), factor=st.sampled_from([2, 3, 4]))
def test_upsample_then_downsample_round_trip(seed, T, factor):
    data = _data(seed, T, 30.0, starts=(0, T // 2) if T >= 4 else (0,))
    up = resample(data, 30.0 * factor)
    assert up.n_sequences == data.n_sequences
    down = resample(up, 30.0)
    assert down.n_frames == data.n_frames
    np.testing.assert_allclose(down.world_pos_mm, data.world_pos_mm, atol=1e-8)
    np.testing.assert_allclose(down.world_rot, data.world_rot, atol=1e-8)
    np.testing.assert_allclose(down.frames, data.frames, atol=1e-7)
    np.testing.assert_array_equal(down.phase, data.phase)


@settings(max_examples=25, deadline=None)
@given(omega=st.floats(-3.0, 3.0), fps=st.floats(17.0, 300.0))
def test_constant_velocity_motion_is_exact_at_any_rate(omega, fps):
    T, src_fps = 40, 120.0
    t = np.arange(T) / src_fps
    axis = np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])
    pos = np.zeros((T, 4, 3)) + (np.array([100.0, -20.0, 5.0]) * t[:, None])[:, None, :] + np.array([0, 0, 90.0])
    rot = Rotation.from_rotvec((omega * t)[:, None] * axis).as_matrix()[:, None].repeat(4, 1)
    data = from_world_poses(pos, rot, np.ones((T, 4), bool), src_fps, np.array([0]), "const")
    out = resample(data, fps)
    t_new = np.arange(out.n_frames) / fps
    assert t_new[-1] <= t[-1] + 1e-9
    np.testing.assert_allclose(out.world_pos_mm[:, 0], np.array([100.0, -20.0, 5.0]) * t_new[:, None] + [0, 0, 90], atol=1e-9)
    expect = Rotation.from_rotvec((omega * t_new)[:, None] * axis).as_matrix()
    np.testing.assert_allclose(out.world_rot[:, 2], expect, atol=1e-9)


def test_mask_needs_both_neighbours():
    data = _data(1, 20, 10.0)
    mask = data.mask.copy()
    mask[5, 12:18] = False
    data = type(data)(**{**data.__dict__, "mask": mask})
    up = resample(data, 20.0)
    assert not up.mask[9, 12] and not up.mask[10, 12] and not up.mask[11, 12]
    assert up.mask[8, 12] and up.mask[12, 12] and up.mask[10, 0]


def test_fill_gaps_interpolates_and_errors_when_never_seen():
    pos, rot = _world(2, 10)
    valid = np.ones((10, 4), bool)
    valid[3:6, 2] = False
    filled_pos, filled_rot = fill_gaps(pos, rot, valid)
    np.testing.assert_array_equal(filled_pos[valid], pos[valid])
    np.testing.assert_allclose(filled_pos[4, 2], pos[2, 2] + (pos[6, 2] - pos[2, 2]) * 0.5)
    valid[:, 3] = False
    with pytest.raises(DataFormatError, match="'right_foot' is never observed"):
        fill_gaps(pos, rot, valid, "x.c3d")


def test_bad_fps():
    with pytest.raises(DataFormatError, match="positive"):
        resample(_data(0, 5, 30.0), 0.0)
