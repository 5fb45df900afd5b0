"""Head-bob signals and hold/thrust detection (Table 1 machinery)."""

import numpy as np
from hypothesis import given, settings, strategies as st

from model_export import headbob


def _staircase(n_bobs=12, hold=20, thrust=25, step_mm=40.0, slip=0.0, seed=0):
    """Monotone head path: holds (flat, slow slip) and smooth thrusts; truth labels."""
    rng = np.random.default_rng(seed)
    pieces, truth, level = [], [], 0.0
    for _ in range(n_bobs):
        h = hold + rng.integers(-3, 4)
        pieces.append(level + slip * np.arange(h))
        truth += [0] * h
        level = pieces[-1][-1]
        s = np.linspace(0, 1, thrust + 1)[1:]
        pieces.append(level + step_mm * (3 * s ** 2 - 2 * s ** 3))
        truth += [1] * thrust
        level = pieces[-1][-1]
    return np.concatenate(pieces), np.array(truth, np.int8)


def test_detection_finds_the_holds_of_a_staircase():
    path, truth = _staircase()
    labels = headbob.detect_phases(path, fps=120.0)
    scores = headbob.precision_recall(labels, truth)
    assert scores["precision"] > 0.9 and scores["recall"] > 0.6
    hold = np.mean(headbob.phase_stds(path, labels, headbob.HOLD))
    thrust = np.mean(headbob.phase_stds(path, labels, headbob.THRUST))
    assert thrust > 10 * hold


def test_detection_fails_on_constant_speed_motion():
    """No head-bob, no holds: a straight ramp has no second-derivative extrema."""
    labels = headbob.detect_phases(np.linspace(0, 500, 600), fps=120.0)
    assert not np.any(labels == headbob.HOLD)


@given(st.floats(10.0, 80.0), st.integers(14, 30))
@settings(max_examples=15, deadline=None)
def test_detection_is_scale_free_in_step_length(step_mm, hold):
    path, truth = _staircase(step_mm=step_mm, hold=hold)
    a = headbob.detect_phases(path, fps=120.0)
    b = headbob.detect_phases(path * 3.0, fps=120.0)
    np.testing.assert_array_equal(a, b)
    assert headbob.precision_recall(a, truth)["precision"] > 0.85


def _walk(T=200, speed_mm=2.0, turn_rad=0.0):
    frames = np.zeros((T, 24))
    frames[1:, 0] = speed_mm
    frames[1:, 3] = turn_rad
    frames[:, 2] = 100.0
    frames[:, 6:9] = (30.0, 0.0, 50.0)
    frames[:, 12:15] = (0.0, 20.0, -100.0)
    frames[:, 18:21] = (0.0, -20.0, -100.0)
    return frames


def test_head_signals_of_a_straight_walk():
    sig = headbob.head_signals(_walk())
    np.testing.assert_allclose(sig["path_length"], 2.0 * np.arange(200), atol=1e-9)
    np.testing.assert_allclose(sig["yaw"], 0.0, atol=1e-9)


def test_head_yaw_follows_body_heading_and_unwraps():
    sig = headbob.head_signals(_walk(T=800, turn_rad=0.01))
    np.testing.assert_allclose(np.diff(sig["yaw"]), np.degrees(0.01), rtol=1e-9)
    assert sig["yaw"][-1] > 360.0


def test_precision_recall_ignores_unknown_frames():
    truth = np.array([0, 0, 1, 1, -1, -1], np.int8)
    det = np.array([0, 1, 1, 0, 0, 0], np.int8)
    r = headbob.precision_recall(det, truth)
    assert r == {"precision": 0.5, "recall": 0.5, "frames": 4}
