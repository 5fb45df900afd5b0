"""Crash safety and clean stop of the session log, through the real daemon process."""

from __future__ import annotations

import signal
import sqlite3


import pytest

from controller.replay import replay
from controller.session_read import read_events, read_frames
from controller.control import request
from conftest import require_egl
from helpers.daemon import start_daemon, stop_daemon, wait_frames, wait_socket, write_config


def _only_session(tmp_path):
    files = sorted((tmp_path / "sessions").glob("*.sqlite"))
    assert len(files) == 1, files
    return files[0]


def test_kill_9_loses_at_most_the_last_flush_interval(tmp_path, rig_bundle):
    require_egl()
    cfg = write_config(tmp_path, rig_bundle, autostart=True)
    proc = start_daemon(cfg)
    try:
        wait_socket(tmp_path / "ctl.sock", proc)
        wait_frames(tmp_path / "ctl.sock", 240)
        frame_at_kill = request(tmp_path / "ctl.sock", "status")["frame"]
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    path = _only_session(tmp_path)
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    db.close()
    rows = read_frames(path)
    last = int(rows["frame_id"][-1])
    # flush interval 0.25 s (<= 0.5 s): at most 0.5 s = 60 frames before the kill are missing
    assert last >= frame_at_kill - 60, (last, frame_at_kill)
    assert list(rows["frame_id"]) == list(range(last + 1))
    assert replay(path).ok  # what survived is a complete, replayable prefix


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly_with_the_log_flushed(tmp_path, rig_bundle, sig):
    require_egl()
    cfg = write_config(tmp_path, rig_bundle, autostart=True)
    proc = start_daemon(cfg)
    wait_socket(tmp_path / "ctl.sock", proc)
    wait_frames(tmp_path / "ctl.sock", 60)
    rc, out = stop_daemon(proc, sig)
    assert rc == 0, out
    path = _only_session(tmp_path)
    end = [e for e in read_events(path) if e["kind"] == "session_end"]
    assert len(end) == 1 and end[0]["detail"]["reason"] == "shutdown"
    rows = read_frames(path)
    assert len(rows["frame_id"]) == end[0]["detail"]["frames"]  # every frame reached the file
    assert not (tmp_path / "ctl.sock").exists()


def test_seconds_runs_exactly_that_many_frames_and_device_gets_stop(tmp_path, rig_bundle):
    require_egl()
    from controller import config
    from controller.daemon import Daemon
    cfg = config.load(write_config(tmp_path, rig_bundle))
    daemon = Daemon(cfg, seconds=0.5, environ={})
    assert daemon.run() == 0
    path = _only_session(tmp_path)
    assert len(read_frames(path)["frame_id"]) == 60  # 0.5 s at 120 Hz
    device = daemon.device
    assert device.link.stopped.is_set()  # STOP was sent and the device answered STOPPED
