"""The synthetic walking pigeon: determinism, gait facts, head bob, markers, parameters."""

import dataclasses

import numpy as np
import pytest

from model_export import synth
from vpigeon.errors import ConfigError

PARAMS = synth.load_params()
FPS = PARAMS.capture_fps


@pytest.fixture(scope="module")
def bird():
    return synth.synthesize(6000, seed=11)


def _within_sequences(data):
    """(T-1,) True where frame t and t+1 belong to the same sequence."""
    same = np.ones(data.n_frames - 1, bool)
    same[data.sequence_starts[1:] - 1] = False
    return same


def test_deterministic_per_seed():
    a, b, c = synth.synthesize(800, 5), synth.synthesize(800, 5), synth.synthesize(800, 6)
    np.testing.assert_array_equal(a.data.frames, b.data.frames)
    np.testing.assert_array_equal(a.markers_mm, b.markers_mm)
    np.testing.assert_array_equal(a.data.mask, b.data.mask)
    assert not np.allclose(a.data.frames, c.data.frames)
    assert a.data.source == "synth:seed=5,frames=800"


def test_sequences_are_trials_of_a_few_seconds_to_a_minute():
    frames = np.array(synth.sequence_lengths(np.random.default_rng(2), 30000, PARAMS))
    assert len(frames) >= 3 and frames.sum() == 30000
    lengths = frames / FPS
    assert lengths.min() >= PARAMS.sequences_min_seconds
    assert lengths.max() <= PARAMS.sequences_max_seconds + PARAMS.sequences_min_seconds


def test_planted_feet_do_not_move_and_feet_alternate(bird):
    same = _within_sequences(bird.data)
    moving = []
    for k in (2, 3):
        step = np.linalg.norm(np.diff(bird.true_pos_mm[:, k], axis=0), axis=1)[same]
        planted = step == 0.0  # exactly still in the world
        assert 0.5 < planted.mean() < 0.75  # stance share of the stride: 1 - swing/2
        z = bird.true_pos_mm[1:, k, 2][same]
        np.testing.assert_allclose(z[planted], PARAMS.gait_foot_height_mm)
        assert z.max() > PARAMS.gait_foot_height_mm + 0.9 * PARAMS.gait_swing_height_mm
        moving.append(~planted)
    assert not np.any(moving[0] & moving[1])  # never both feet off the ground


def test_head_holds_still_and_thrusts_about_one_step(bird):
    data, same = bird.data, _within_sequences(bird.data)
    head = bird.true_pos_mm[:, 1]
    speed = np.linalg.norm(np.diff(head, axis=0), axis=1) * FPS
    in_hold = (data.phase[1:] == 0) & (data.phase[:-1] == 0) & same
    assert speed[in_hold].max() <= PARAMS.head_slip_mm_s * 1.0001  # only the small slip
    yaw = np.unwrap(np.arctan2(bird.true_rot[:, 1, 1, 0], bird.true_rot[:, 1, 0, 0]))
    yaw_rate = np.degrees(np.abs(np.diff(yaw))) * FPS
    assert yaw_rate[in_hold].max() <= PARAMS.head_yaw_slip_deg_s * 1.0001
    # each thrust carries the head forward by about one step length
    edges = np.flatnonzero(np.diff(data.phase.astype(int)))
    starts = edges[data.phase[edges] == 0] + 1
    ends = edges[data.phase[edges] == 1] + 1
    jumps = [np.linalg.norm(head[e, :2] - head[s - 1, :2]) for s in starts for e in ends[ends > s][:1]
             if data.phase[s - 1] == 0 and np.searchsorted(data.sequence_starts, s, "right") ==
             np.searchsorted(data.sequence_starts, e, "right")]
    lo, hi = PARAMS.gait_step_length_mm
    assert lo * 0.9 < np.median(jumps) < hi * 1.1


def test_step_rate_and_hold_share(bird):
    phase = bird.data.phase
    holds = np.sum((phase[1:] == 0) & (phase[:-1] == 1))
    rate = holds / (bird.data.n_frames / FPS)
    assert 2.0 <= rate <= 3.0
    assert 0.35 <= np.mean(phase == 0) <= 0.65


def test_measured_poses_match_truth_where_observed(bird):
    data = bird.data
    err = np.linalg.norm(data.world_pos_mm - bird.true_pos_mm, axis=-1)  # (T, 4)
    seen = data.mask.reshape(-1, 4, 6).all(axis=2)
    assert np.median(err[seen]) < 3 * PARAMS.capture_marker_noise_mm
    assert err[seen].max() < 2.0
    assert not seen[:, 2:].all()  # feet do get occluded
    assert seen[:, :2].mean() > 0.97  # body and head rarely (single-marker dropouts only)


def test_foot_gaps_are_runs_of_frames(bird):
    hidden = ~bird.valid[:, 8:12].any(axis=1)
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate(([0], hidden.astype(int), [0])))))[::2]
    assert runs.size > 0 and np.median(runs) >= PARAMS.occlusion_foot_gap_frames[0]


def test_head_bob_separates_hold_and_thrust(bird):
    """Table-1 style check on the measured data: hold std << thrust std (path length)."""
    data = bird.data
    head = data.world_pos_mm[:, 1, :2]
    stds = {0: [], 1: []}
    for a, b in data.sequence_bounds():
        path = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(head[a:b], axis=0), axis=1))))
        phase = data.phase[a:b]
        cuts = np.flatnonzero(np.diff(phase)) + 1
        for run in np.split(np.arange(b - a), cuts)[1:-1]:
            stds[int(phase[run[0]])].append(path[run].std())
    hold, thrust = np.mean(stds[0]), np.mean(stds[1])
    assert thrust / hold >= 5.0, (hold, thrust)
    assert hold < 2.0


def test_params_name_bad_keys(tmp_path):
    text = synth.DEFAULT_PARAMS.read_text().replace("slip_mm_s", "slipp_mm_s")
    (tmp_path / "p.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \[head.slipp_mm_s\], missing key\(s\) \[head.slip_mm_s\]"):
        synth.load_params(tmp_path / "p.toml")
    (tmp_path / "q.toml").write_text("[capture\nfps=1")
    with pytest.raises(ConfigError, match="q.toml"):
        synth.load_params(tmp_path / "q.toml")


def test_every_parameter_is_documented():
    text = synth.DEFAULT_PARAMS.read_text()
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith("#") and not line.startswith("["):
            assert "#" in line or line.split("=")[0].strip() in ("body", "head", "left_foot", "right_foot"), line


def test_too_few_frames():
    with pytest.raises(ConfigError, match="at least 2"):
        synth.synthesize(1, 0)


def test_custom_params_take_effect():
    slow = dataclasses.replace(PARAMS, speed_min_mm_s=100.0, speed_max_mm_s=101.0, body_sway_mm=0.0)
    result = synth.synthesize(1200, 1, slow)
    body = result.true_pos_mm[:, 0, :2]
    speed = np.linalg.norm(np.diff(body, axis=0), axis=1) * FPS
    assert np.median(speed) == pytest.approx(100.5, rel=0.1)
