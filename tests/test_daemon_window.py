"""The daemon with the window target (fullscreen, swap interval 1) under Xvfb."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import run_xvfb
from controller.session_read import read_frames, read_meta
from helpers.daemon import ROOT, write_config


@pytest.fixture(scope="module")
def xvfb_display():
    with run_xvfb("320x240x24") as display:
        yield display


def test_window_daemon_runs_a_session(tmp_path, rig_bundle, xvfb_display):
    cfg = write_config(tmp_path, rig_bundle)
    cfg.write_text(cfg.read_text().replace("[display]\n", '[display]\ntarget = "window"\nmonitor = "0"\n'))
    env = {**os.environ, "DISPLAY": xvfb_display}
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.run([sys.executable, "-m", "vpigeon.cli", "run", "--config", str(cfg), "--seconds", "1"],
                          env=env, cwd=ROOT, capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    (session,) = sorted((tmp_path / "sessions").glob("*.sqlite"))
    rows = read_frames(session)
    assert len(rows["frame_id"]) == 120
    shown = rows["dropped"] == 0
    assert shown.sum() > 30
    # paced by the schedule, not run ahead: no frame was presented before its slot's lead time
    period = read_meta(session)["period_ns"]
    early = rows["scheduled_ns"][shown] - rows["started_ns"][shown]
    assert early.max() <= period, early.max()
    assert read_meta(session)["config"]["display"]["target"] == "window"
