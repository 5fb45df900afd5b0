"""The content process: the same frames as the in-process engine, mode changes at a reported slot,
paced by the schedule, and a dead child is an error that says so."""

from __future__ import annotations

import time

import numpy as np
import pytest

from controller import config
from controller.content_proc import ContentProcess
from controller.records import Mode
from controller.runtime_model import RuntimeModel
from controller.session_factory import SessionFactory
from vpigeon.errors import ModelError


def _cfg(bundle):
    return config.from_dict({"model": {"bundle": str(bundle)}})


def _wait_produced(content, n, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while content.ring.produced < n:
        content.poll()
        assert time.monotonic() < deadline, f"only {content.ring.produced} of {n} slots"
        time.sleep(0.002)


def _wait_reply(content, attr, timeout_s=10.0):
    """Poll the child until ``content.<attr>`` (applied / refused) holds a reply."""
    deadline = time.monotonic() + timeout_s
    while not getattr(content, attr):
        content.poll()
        assert time.monotonic() < deadline, f"no {attr} reply within {timeout_s} s"
        time.sleep(0.002)


def _take(content, n):
    """Read slots 0..n-1 from the ring as they come (releasing rows), like the loop does."""
    ring = content.ring
    pose, pos = np.zeros((n, 24), np.float32), np.zeros((n, 4, 3), np.float32)
    for k in range(n):
        _wait_produced(content, k + 1)
        i = k % ring.capacity
        assert ring.slot[i] == k
        pose[k], pos[k] = ring.pose[i], ring.world_pos_mm[i]
        ring.release(k + 1)
        content.fill(k + 1)
    return pose, pos


def test_child_frames_equal_the_in_process_engine(rig_bundle):
    cfg = _cfg(rig_bundle)
    content = ContentProcess(cfg, capacity=32, lead=8)
    try:
        assert content.info["order"] > 0 and content.info["pid"] == content.proc.pid
        content.start("generate", 7, None)
        pose, pos = _take(content, 100)
    finally:
        content.close()
    engine = SessionFactory(cfg, RuntimeModel.load(rig_bundle), None, with_log=False).engine()
    engine.set_mode("generate", 7, None)
    for k in range(100):
        engine.advance_to_slot(k)
        assert engine.frame.tobytes() == pose[k].tobytes(), k
        assert engine.out_pos_mm.tobytes() == pos[k].tobytes(), k
    assert content.proc.poll() == 0  # a clean close


def test_mode_change_reports_its_slot_and_matches_the_engine(rig_bundle):
    cfg = _cfg(rig_bundle)
    content = ContentProcess(cfg, capacity=32, lead=8)
    try:
        content.start("generate", 3, None)
        _take(content, 20)
        request = content.set_mode("hold", 0, None)
        _wait_reply(content, "applied")
        (req, slot, _step), = content.applied
        assert req == request and 20 <= slot <= 20 + 32
        ring = content.ring
        ring.release(slot + 1)  # before the anchor the child stays `lead` past what was consumed:
        content.fill(slot + 1)  # consume up to the slot (capacity 32 > lead 8: its row stays)
        _wait_produced(content, slot + 1)
        assert ring.mode[slot % ring.capacity] == Mode.HOLD and ring.mode[(slot - 1) % ring.capacity] == Mode.GENERATE
    finally:
        content.close()


def test_after_the_anchor_the_child_keeps_its_lead_without_the_loop(rig_bundle):
    from controller.schedule import FrameSchedule
    content = ContentProcess(_cfg(rig_bundle), capacity=256, lead=4)
    try:
        content.start("generate", 1, None)
        _wait_produced(content, 4)
        time.sleep(0.1)
        assert content.ring.produced == 4  # before the anchor: `lead` past what the loop consumed
        t0 = time.monotonic_ns()
        content.anchor(t0, 120.0)
        time.sleep(0.3)  # the loop consumes nothing (a stalled loop)
        due = FrameSchedule(t0, 120.0).slots_due_by(time.monotonic_ns())
        assert content.ring.produced >= min(due, 256) - 8  # it kept up with the schedule
        assert content.ring.produced <= due + 4 + 1       # ... and not more than `lead` ahead
    finally:
        content.close()


def test_a_dead_child_is_an_error_that_says_so(rig_bundle):
    content = ContentProcess(_cfg(rig_bundle), capacity=16, lead=4)
    try:
        content.proc.kill()
        content.proc.wait(5)
        with pytest.raises(ModelError, match="content process"):
            content.start("generate", 1, None)
    finally:
        content.close()


def test_a_mode_change_the_child_cannot_make_is_refused_and_the_mode_goes_on(rig_bundle, tmp_path):
    from model_export import container
    from model_export.synth import synthesize
    from controller.trial import load_trial
    path = tmp_path / "trial.npz"
    container.save(path, synthesize(120, seed=2).data)
    trial = load_trial(path)  # checked by the loop process ...
    path.unlink()  # ... and gone before the content process reads it
    content = ContentProcess(_cfg(rig_bundle), capacity=32, lead=8)
    try:
        content.start("generate", 3, None)
        _take(content, 10)
        request = content.set_mode("playback", 0, trial)
        _wait_reply(content, "refused")
        (req, error, hint), = content.refused
        assert req == request and "trial.npz" in error and not content.applied
        _take_more = content.ring.produced + 20
        _wait_produced(content, min(_take_more, content.ring.consumed + 8))
        assert content.ring.mode[(content.ring.produced - 1) % 32] == Mode.GENERATE  # still generating
    finally:
        content.close()
