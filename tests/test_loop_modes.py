"""Modes and hand-over, interpolation and the arena (fake clock; playback on the real RuntimeModel)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.records import COL_DROPPED, COL_MODE, MODE_CODES
from controller.trial import load_trial
from controller.interfaces import FrameModel, RenderTarget, SyncDevice
from helpers.loop import RecordingDevice, RecordingTarget, WalkModel, make_rig, ring_rows
from vpigeon.errors import ConfigError, DataFormatError


def _step(loop, n):
    for _ in range(n):
        loop.step()


def _started(table=None, **kw):
    loop, runs, target, device, clock = make_rig(table, **kw)
    loop.submit("start", {"seed": 2})
    loop.apply_commands()
    return loop, runs[0], target, device


def test_hold_keeps_the_bird_still_and_blank_draws_background():
    loop, run, target, _ = _started()
    target.keep_poses = True
    _step(loop, 50)
    loop.submit("mode", {"mode": "hold"})
    loop.apply_commands()
    _step(loop, 30)
    loop.submit("mode", {"mode": "blank"})
    loop.apply_commands()
    _step(loop, 10)
    times, flags, pose, pos = ring_rows(run)
    held = slice(50, 80)
    assert np.all(flags[held, COL_MODE] == MODE_CODES["hold"])
    assert np.all(pose[held][:, [0, 1, 3]] == 0)
    assert np.all(pos[50:80] == pos[50])  # not moving
    assert np.any(pos[49] != pos[10])  # it was walking before
    assert [k for k, _ in target.draws[-10:]] == ["blank"] * 10
    assert np.all(flags[80:90, COL_MODE] == MODE_CODES["blank"])


def test_generate_hand_over_reseeds_with_the_frames_shown():
    loop, run, _, _ = _started()
    _step(loop, 40)
    loop.submit("mode", {"mode": "generate", "seed": 9})
    loop.apply_commands()
    seed, history = loop.run_.engine.model.resets[-1]
    _, _, pose, _ = ring_rows(run)
    assert seed == 9
    assert np.array_equal(history, pose[39:27:-1])  # last 12 frames, lag 1 first


def test_model_rate_below_display_rate_is_interpolated():
    loop, run, _, _ = _started({"model": {"fps": 60.0}})
    _step(loop, 41)
    times, flags, pose, pos = ring_rows(run)
    # even slots show model frames; odd slots lie halfway between their neighbours
    mid = 0.5 * (pos[0:39:2] + pos[2:41:2])
    assert np.allclose(pos[1:40:2], mid, atol=1e-3)
    rot = run.ring.world_rot[:41]
    eye = np.einsum("tsij,tsik->tsjk", rot, rot)
    assert np.allclose(eye, np.eye(3), atol=1e-5)
    assert run.engine.steps == 21  # model frames 0..20 for display slots 0..40


def test_arena_keeps_the_walking_bird_inside():
    # the walk model goes 2 mm/frame straight ahead: without the arena it would be 7 m away after 30 s
    loop, run, _, _ = _started({"arena": {"radius_mm": 300.0, "margin_mm": 100.0},
                                "loop": {"ring_records": 4000}})
    _step(loop, 3600)
    r = run.ring.world_pos_mm[:3600, 0, :2]
    dist = np.hypot(r[:, 0], r[:, 1])
    assert dist.max() <= 300.0 + 1e-3
    assert dist[-600:].max() > 150  # still walking around, not stuck at the centre
    assert np.ptp(r[:, 0]) > 300


def test_commands_outside_their_state_are_refused_with_the_allowed_list():
    loop, runs, *_ = make_rig()
    replies = []
    loop.submit("mode", {"mode": "hold"}, replies.append)
    loop.submit("stop", {}, replies.append)
    loop.apply_commands()
    assert not replies[0]["ok"] and "not allowed in state 'idle'" in replies[0]["error"]
    assert "start" in replies[1]["error"] and loop.state == "idle"


def _save_trial(path, frames, mask, fps):
    np.savez(path, format=np.array("vpigeon-mocap"), version=np.array(1), frames=frames, mask=mask,
             fps=np.array(fps), segments=np.array(["body", "head", "left_foot", "right_foot"]),
             sequence_starts=np.array([0]), start_poses=np.zeros((1, 3)), source=np.array("test"))


def test_trial_reader_refusals(tmp_path):
    with pytest.raises(DataFormatError, match=".npz containers only") as err:
        load_trial(tmp_path / "walk.bvh")
    assert "vpigeon convert" in err.value.hint
    bad = tmp_path / "bad.npz"
    np.savez(bad, format=np.array("other"))
    with pytest.raises(DataFormatError, match="format"):
        load_trial(bad)
    loop, *_ = make_rig()
    t = tmp_path / "t.npz"
    _save_trial(t, np.zeros((10, 24)), np.ones((10, 24), bool), 100.0)
    with pytest.raises(ConfigError, match="fps"):
        loop.resolve_mode({"mode": "playback", "trial": str(t)})
    with pytest.raises(ConfigError, match="trial"):
        loop.resolve_mode({"mode": "playback"})


def test_playback_fills_missing_feet_online_with_the_real_model(tmp_path, rig_bundle):
    from controller.runtime_model import RuntimeModel
    from model_export import container
    from model_export.synth import synthesize

    data = synthesize(300, seed=3).data
    trial_path = tmp_path / "trial.npz"
    container.save(trial_path, data)
    trial = load_trial(trial_path)
    assert (~trial.known).any()  # the synthetic capture has occluded feet
    model = RuntimeModel.load(rig_bundle)
    loop, runs, *_ = make_rig(model=model)
    loop.submit("start", {"seed": 4, "mode": "playback", "trial": str(trial_path)})
    loop.apply_commands()
    _step(loop, 200)
    _, flags, pose, _ = ring_rows(runs[0])
    assert np.all(flags[:, COL_MODE] == MODE_CODES["playback"]) and not flags[:, COL_DROPPED].any()
    known = trial.known[:200]
    assert np.array_equal(pose[known], trial.frames[:200][known])  # observed dims pass through
    assert np.all(np.isfinite(pose)) and np.any(pose[~known] != 0)  # missing dims are filled in


def test_fixtures_implement_the_protocols():
    from controller.clock import FakeClock
    clock = FakeClock()
    assert isinstance(WalkModel(), FrameModel)
    assert isinstance(RecordingTarget(clock), RenderTarget)
    assert isinstance(RecordingDevice(), SyncDevice)
