"""The left-right mirror image used to augment training data (model_export.mirror)."""

import numpy as np
import pytest

from controller import kinematics as K
from helpers.kinematics import random_world
from model_export import mirror, synth
from model_export.fit import prepare_training_data
from model_export.realism import mean_turn_rates


@pytest.fixture(scope="module")
def walk():
    return synth.synthesize(2400, seed=4).data


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mirrored_frames_are_the_representation_of_the_mirrored_world(seed):
    pos, rot = random_world(seed, 40)
    frames, start = K.world_to_representation(pos, rot)
    mpos, mrot = mirror.mirror_world(pos, rot)
    expected, mstart = K.world_to_representation(mpos, mrot)
    np.testing.assert_allclose(mirror.mirror_frames(frames), expected, atol=1e-9)
    assert mstart.xy_mm[1] == pytest.approx(-start.xy_mm[1])
    assert mstart.heading_rad == pytest.approx(-start.heading_rad)


def test_the_mirror_of_the_mirror_is_the_original_and_the_feet_swap(walk):
    frames = walk.frames
    twice = mirror.mirror_frames(mirror.mirror_frames(frames))
    np.testing.assert_array_equal(twice, frames)
    once = mirror.mirror_frames(frames)
    np.testing.assert_array_equal(once[:, 12:15] * [1, -1, 1], frames[:, 18:21])
    np.testing.assert_array_equal(once[:, 3], -frames[:, 3])


def test_mirrored_container_integrates_to_the_mirrored_walk(walk):
    m = mirror.mirror_data(walk)
    assert m.source == f"mirror:{walk.source}" and m.n_frames == walk.n_frames
    for index, (a, b) in enumerate(walk.sequence_bounds()):
        pos, _ = K.representation_to_world(m.frames[a:b], m.start_pose(index))
        np.testing.assert_allclose(pos, m.world_pos_mm[a:b], atol=1e-6)
    np.testing.assert_allclose(m.world_pos_mm[:, 2, 1], -walk.world_pos_mm[:, 3, 1])


def test_data_with_its_mirror_has_no_net_turn(walk):
    runs = [walk.frames[a:b] for a, b in walk.sequence_bounds()]
    assert abs(np.mean(mean_turn_rates(runs, walk.fps))) > 0.1  # this walk turns one way
    data = prepare_training_data([walk], mirror=True)
    heading_change = data.frames_norm[:, 3] * data.std[3] + data.mean[3]
    assert data.mean[3] == pytest.approx(0.0, abs=1e-12)
    assert data.mean[1] == pytest.approx(0.0, abs=1e-9)
    plain = prepare_training_data([walk])
    assert len(heading_change) == 2 * len(plain.frames_norm)
    assert data.data_hash == plain.data_hash  # the hash names the data given, not the augmentation
