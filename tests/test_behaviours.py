"""Behaviours steer the generated gait relative to a live bird (the bundled paper-size CRBM, 120 fps).

Each test runs the content engine slot by slot in closed-loop mode against a
live bird whose pose is known exactly at each slot (no clock, no sampling).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import config
from controller.records import TCOL_FREEZE, TCOL_POSE, TCOL_SPEED, TCOL_STATE, TrackState
from controller.runtime_model import RuntimeModel
from controller.session_factory import SessionFactory
from helpers.tracking import PathTrack
from vpigeon.errors import ConfigError

FPS = 120.0


@pytest.fixture(scope="module")
def model():
    return RuntimeModel.load(config.DEFAULT_BUNDLE)


class ScriptTrack:
    """A live bird standing at ``at(t_s) -> (x, y)`` (facing +x), or absent where ``at`` returns None."""

    def __init__(self, at):
        self.at = at

    def read(self, k, track_int, track_float):
        xy = self.at(k / FPS)
        if xy is None:
            track_int[TCOL_STATE] = TrackState.LOST
            return TrackState.LOST
        track_int[TCOL_STATE] = TrackState.TRACKING
        track_float[TCOL_POSE] = [xy[0], xy[1], 100.0, 1.0, 0.0, 0.0, 0.0]
        return TrackState.TRACKING


def _engine(model, track, behaviour: dict, arena_mm=5000.0):
    cfg = config.from_dict({"tracking": {"url": "sim://circle"}, "arena": {"radius_mm": arena_mm},
                            "behaviour": [{"name": "b", **behaviour}]})
    engine = SessionFactory(cfg, model, None, with_log=False, track=track).engine()
    engine.set_mode("closedloop", 3, None, "b")
    return engine


def _run(engine, seconds):
    """Per slot: t (s), body x, y, heading, live x, y, live heading, turn, speed, freeze, the frame."""
    rows, frames = [], []
    for k in range(int(seconds * FPS)):
        engine.advance_to_slot(k)
        tf = engine.track_float
        q = tf[3:7]
        live_h = math.atan2(2 * (q[1] * q[2] + q[0] * q[3]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        rows.append((k / FPS, *engine.out_pos_mm[0, :2], engine.integrator.heading_rad, tf[0], tf[1], live_h,
                     tf[7], tf[TCOL_SPEED], tf[TCOL_FREEZE]))
        frames.append(engine.frame.copy())
    return np.array(rows), np.array(frames)


def _bearing_error_deg(r, away=False):
    bearing = np.arctan2(r[:, 5] - r[:, 2], r[:, 4] - r[:, 1]) + (math.pi if away else 0.0)
    return np.degrees((bearing - r[:, 3] + math.pi) % (2 * math.pi) - math.pi)


@pytest.mark.parametrize("url, speed, away, bound_deg", [
    ("sim://circle?radius_mm=300&period_s=8&phase_deg=90", 0.0, False, 2.0),  # 45 deg/s around it
    ("sim://circle?radius_mm=300&period_s=8&phase_deg=90", 0.0, True, 2.0),
    ("sim://circle?radius_mm=300&period_s=8&center_mm=0,600", 0.0, False, 10.0),  # off-centre: 8-90 deg/s
    ("sim://circle?radius_mm=600&period_s=16&phase_deg=90", 0.5, False, 5.0),  # walking while orienting
])
def test_orient_keeps_the_heading_error_small_against_a_circling_bird(model, url, speed, away, bound_deg):
    r, _ = _run(_engine(model, PathTrack(url), {"kind": "orient", "speed_scale": speed, "away": away}), 10.0)
    err = np.abs(_bearing_error_deg(r, away))
    settled = r[:, 0] > 3.0  # PI heading control: ~1 s time constant
    assert err[settled].max() < bound_deg, err[settled].max()
    assert err[:12].max() > 45.0  # it did have to turn (the test is not trivially met)


def test_approach_settles_at_the_preferred_distance(model):
    track = ScriptTrack(lambda t: (700.0, 250.0))
    r, _ = _run(_engine(model, track, {"kind": "approach", "distance_mm": 300.0}), 8.0)
    d = np.hypot(r[:, 4] - r[:, 1], r[:, 5] - r[:, 2])
    assert d[0] > 700 and d.min() > 290.0  # never runs into it
    assert np.all(np.abs(d[r[:, 0] > 5.0] - 300.0) < 10.0), d[r[:, 0] > 5.0].max()
    assert np.all(r[r[:, 0] > 6.0, 8] < 0.05)  # and stands there


def test_follow_keeps_close_to_the_point_behind_a_walking_bird(model):
    track = PathTrack("sim://circle?radius_mm=300&period_s=12")  # ~157 mm/s, the gait's own speed
    r, _ = _run(_engine(model, track, {"kind": "follow", "distance_mm": 250.0}), 12.0)
    gx = r[:, 4] - 250.0 * np.cos(r[:, 6])
    gy = r[:, 5] - 250.0 * np.sin(r[:, 6])
    lag = np.hypot(gx - r[:, 1], gy - r[:, 2])
    settled = r[:, 0] > 6.0
    assert lag[settled].max() < 150.0, lag[settled].max()
    walked = np.hypot(*np.diff(r[settled][:, 1:3], axis=0).T).sum()
    assert walked > 0.5 * 157 * 6  # it walks along, it does not wait


def test_freeze_holds_the_posture_and_the_gait_resumes_where_it_stopped(model):
    track = ScriptTrack(lambda t: (150.0, 0.0) if 1.0 <= t < 3.0 else (3000.0, 0.0))
    r, frames = _run(_engine(model, track, {"kind": "avoid", "react": "freeze", "threshold_mm": 250.0}), 4.0)
    frozen = r[:, 9] == 1.0
    first, last = np.flatnonzero(frozen)[[0, -1]]
    assert first == int(1.0 * FPS) and last == int(3.0 * FPS) - 1  # exactly while it was close
    assert np.all(frames[first:last + 1, 6:] == frames[first, 6:])  # the posture is held
    assert np.all(r[first:last + 1, 1:4] == r[first, 1:4])  # and the body stands still
    jump = np.abs(frames[last + 1] - frames[last])[6:].max()
    typical = np.abs(np.diff(frames[:first], axis=0))[:, 6:].max()
    assert jump <= typical  # the gait resumes continuously: the next model frame follows the held one


def test_retreat_walks_away_until_past_the_hysteresis(model):
    track = ScriptTrack(lambda t: (150.0, 0.0))
    behaviour = {"kind": "avoid", "react": "retreat", "threshold_mm": 250.0, "hysteresis_mm": 100.0}
    r, _ = _run(_engine(model, track, behaviour), 8.0)
    d = np.hypot(r[:, 4] - r[:, 1], r[:, 5] - r[:, 2])
    steered = (r[:, 7] != 0.0) | (r[:, 8] != 1.0)  # turn added or speed scaled: retreating
    end = np.flatnonzero(~steered)[0]  # the first retreat ends here; then the plain gait
    assert end > 1 and np.any(r[:end, 8] > 1.4)  # it walked away at 1.5 x the gait's speed
    # a frame's steering is decided from where the body was after the frame before
    assert d[end - 2] <= 350.0 < d[end - 1]  # it stopped retreating just past 250 + 100 mm
    assert np.all(steered[1:][d[:-1] < 250.0])  # whenever the gait brings it back within 250 mm, it retreats


def test_without_tracking_the_closed_loop_is_exactly_open_loop_generate(model):
    lost = _run(_engine(model, ScriptTrack(lambda t: None), {"kind": "orient"}), 2.0)
    cfg = config.from_dict({"arena": {"radius_mm": 5000.0}})
    engine = SessionFactory(cfg, model, None, with_log=False).engine()
    engine.set_mode("generate", 3, None)
    generated = _run(engine, 2.0)
    assert lost[1].tobytes() == generated[1].tobytes()  # the same frames
    assert lost[0][:, 1:4].tobytes() == generated[0][:, 1:4].tobytes()  # and the same body path


def test_prefetched_model_frames_give_the_same_closed_loop(model):
    track = PathTrack("sim://circle?radius_mm=300&period_s=8")
    plain = _engine(model, track, {"kind": "approach"})
    ahead = _engine(RuntimeModel.load(config.DEFAULT_BUNDLE), track, {"kind": "approach"})
    for k in range(240):
        while k % 7 == 0 and ahead.prefetch():  # fill the queue now and then, as the content process does
            pass
        plain.advance_to_slot(k)
        ahead.advance_to_slot(k)
        assert plain.out_pos_mm.tobytes() == ahead.out_pos_mm.tobytes(), k
        assert plain.track_float.tobytes() == ahead.track_float.tobytes(), k


@pytest.mark.parametrize("table, words", [
    ([{"name": "x", "kind": "orient", "distance_mm": 3.0}], "not used by kind 'orient'"),
    ([{"name": "x", "kind": "sing"}], "behaviour[0].kind must be one of orient, approach, follow, avoid"),
    ([{"name": "x", "kind": "approach", "max_speed_scale": -1.0}], "behaviour[0].max_speed_scale"),
    ([{"name": "x", "kind": "avoid", "react": "faint"}], "behaviour[0].react"),
    ([{"name": "x", "kind": "orient"}, {"name": "x", "kind": "approach"}], "a second behaviour called 'x'"),
    ([{"kind": "orient"}], "has no name"),
])
def test_behaviour_tables_are_validated(table, words):
    with pytest.raises(ConfigError, match=words.replace("[", r"\[").replace("]", r"\]")):
        config.from_dict({"behaviour": table})


def test_the_documented_example_behaviours_are_the_defaults():
    from pathlib import Path
    example = config.load(Path(__file__).resolve().parents[1] / "docs" / "example-rig.toml")
    assert example.behaviours == config.DEFAULT_BEHAVIOURS
