"""Realism metrics (model_export.realism) and the whole-thrust head-bob detector vs ground truth."""

import numpy as np
import pytest

from model_export import headbob, realism, synth
from model_export.evaluate import body_head_runs

FPS = 120.0


@pytest.fixture(scope="module")
def walk():
    """Synthetic test data (not seed 1, on which the detector was tuned) and its runs."""
    data = synth.synthesize(7200, seed=23).data
    return data, body_head_runs(data)


def _steady(T, speed_mm_frame, turn_rad_frame, bob_phase=0.0):
    frames = np.zeros((T, 24))
    frames[1:, 0] = speed_mm_frame
    frames[1:, 3] = turn_rad_frame
    frames[:, 2] = 95.0
    frames[:, 6] = 75.0 + 20.0 * np.sin(2 * np.pi * 2.3 * np.arange(T) / FPS + bob_phase)
    frames[:, 12:15] = (0.0, 22.0, -90.0)
    frames[:, 18:21] = (0.0, -22.0, -90.0)
    return frames


def test_turn_rate_speed_and_circling_of_constructed_walks(walk):
    _, data_runs = walk
    circling = [_steady(1200, 1.5, np.deg2rad(30.0) / FPS, p) for p in (0.0, 2.0)]
    section, samples = realism.realism(data_runs, circling, FPS)
    np.testing.assert_allclose(samples["model"]["turn_rate"], 30.0, rtol=1e-9)
    half = np.deg2rad(30.0) * realism.WINDOW_S / 2                       # the window's chord of the arc
    np.testing.assert_allclose(samples["model"]["speed"], 1.5 * FPS * np.sin(half) / half, rtol=1e-3)
    assert section["circling"] is True and section["mean_turn_rate_deg_s"] == pytest.approx([30.0, 30.0])
    assert section["turn_rate_median_deg_s"]["model"] == pytest.approx(30.0)
    straight = [_steady(1200, 1.5, 0.0)]
    section, _ = realism.realism(data_runs, straight, FPS)
    assert section["circling"] is False and section["seed_corr_max"] is None


def test_seed_correlation_sees_copies_and_independent_runs(walk):
    _, data_runs = walk
    same = [_steady(1200, 1.5, 0.001), _steady(1200, 1.5, 0.001)]
    assert realism.seed_correlation(same, FPS)["head_offset"] == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    noisy = []
    for _ in range(3):
        f = _steady(1200, 1.5, 0.0)
        f[:, 6] = 75.0 + rng.standard_normal(1200)
        f[1:, 3] = 0.002 * rng.standard_normal(1199)
        noisy.append(f)
    corr = realism.seed_correlation(noisy, FPS)
    assert corr["head_offset"] < 0.2 and corr["turn_rate"] < 0.3


def test_data_against_other_data_is_close_and_gait_figures_are_the_generators(walk):
    data, data_runs = walk
    other = body_head_runs(synth.synthesize(7200, seed=24).data)
    section, samples = realism.realism(data_runs, other, FPS)
    for key in ("turn_rate_ks", "speed_ks", "thrust_s_ks", "duty_factor_ks", "lr_phase_ks"):
        assert section[key] < 0.3, (key, section[key])
    p = synth.load_params()
    stance = 1.0 - p.gait_swing_fraction / 2.0                         # 0.625 of a stride
    assert abs(section["duty_factor_median"]["data"] - stance) < 0.05
    assert abs(section["lr_phase_median"]["data"] - 0.5) < 0.05
    assert abs(section["thrust_s_median"]["data"] - p.gait_thrust_seconds) < 0.025
    truth_rate = np.sum((data.phase[1:] == 0) & (data.phase[:-1] == 1)) / (data.n_frames / FPS)
    assert abs(section["bob_freq_median"]["data"] - truth_rate) < 0.35
    assert 0.5 < section["hold_path_std_ratio"] < 2.0


def test_detector_measures_whole_thrusts_against_ground_truth(walk):
    """Issue 12: the detector found only the core of each thrust (15.4 mm vs 22.7 mm of truth)."""
    data, _ = walk
    runs = [(a, b) for a, b in data.sequence_bounds()]
    stds = {"detected": {0: [], 1: []}, "truth": {0: [], 1: []}}
    agree, assigned = [], []
    for a, b in runs:
        path = headbob.head_signals(data.frames[a:b])["path_length"]
        labels = headbob.detect_phases(path, FPS)
        truth = data.phase[a:b]
        for phase in (0, 1):
            stds["detected"][phase] += headbob.phase_stds(path, labels, phase)
            stds["truth"][phase] += headbob.phase_stds(path, truth, phase)
        keep = labels >= 0
        agree.append(np.sum(labels[keep] == truth[keep]))
        assigned.append(keep.sum())
    thrust = {k: np.mean(v[1]) for k, v in stds.items()}
    hold = {k: np.mean(v[0]) for k, v in stds.items()}
    assert abs(thrust["detected"] / thrust["truth"] - 1.0) < 0.1, thrust
    assert abs(hold["detected"] / hold["truth"] - 1.0) < 0.2, hold
    assert sum(agree) / sum(assigned) > 0.95 and sum(assigned) / data.n_frames > 0.9
