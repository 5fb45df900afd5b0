"""The daemon with the window target under Xvfb: a session, the measured refresh refused or
allowed, Esc and closing the window end it cleanly, and a display that goes away mid-session
(Xvfb killed) ends it in its safe state with the reason logged."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time

import pytest

from conftest import run_xvfb, start_xvfb
from controller.session_read import read_events, read_frames, read_meta
from helpers.daemon import ROOT, wait_frames, wait_socket, write_config
from helpers.display import close_windows, display_env, press_key

WINDOW = '[display]\ntarget = "window"\nmonitor = "0"\nwidth_px = 320\nheight_px = 240\n'


@pytest.fixture(scope="module")
def xvfb_display():
    with run_xvfb("320x240x24") as display:
        yield display


def _window_config(tmp_path, bundle, allow: bool = True, autostart: bool = False):
    cfg = write_config(tmp_path, bundle, autostart=autostart)
    extra = "allow_refresh_mismatch = true\n" if allow else ""
    cfg.write_text(cfg.read_text().replace("[display]\nwidth_px = 96\nheight_px = 64\n", WINDOW + extra))
    return cfg


def _run(cfg, display, *args, timeout=120):
    return subprocess.run([sys.executable, "-m", "vpigeon.cli", "run", "--config", str(cfg), *args],
                          env=display_env(display), cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def _session(tmp_path):
    (session,) = sorted((tmp_path / "sessions").glob("*.sqlite"))
    return session


def test_window_daemon_runs_a_session(tmp_path, rig_bundle, xvfb_display):
    proc = _run(_window_config(tmp_path, rig_bundle), xvfb_display, "--seconds", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "not paced by a vblank" in proc.stderr  # Xvfb: warned, scheduled on the configured rate
    session = _session(tmp_path)
    rows, meta = read_frames(session), read_meta(session)
    assert len(rows["frame_id"]) == 120
    shown = rows["dropped"] == 0
    assert shown.any(), rows["drop_reason"]  # how many: load-dependent (Xvfb's swap is a CPU copy)
    assert set(rows["present_source"][shown]) == {1}  # host time after swap (no OML under Xvfb)
    # paced by the schedule, not run ahead: no frame started before its slot's lead time
    period = meta["period_ns"]
    early = rows["scheduled_ns"][shown] - rows["started_ns"][shown]
    assert early.max() <= period, early.max()
    assert meta["config"]["display"]["target"] == "window"
    timing = meta["display_timing"]
    assert timing["paced"] is False and timing["source"] == "host" and timing["rate"] is None
    display = meta["rig"]["display"]
    assert display["framebuffer_px"] == [320, 240] and display["fullscreen"] is True
    assert display["monitor_info"]["display"] == f"{xvfb_display}.0"
    assert display["monitor_info"]["name"] == "screen" and display["flip_times"] == "host after swap"


def test_unpaced_refresh_is_refused_without_allow_refresh_mismatch(tmp_path, rig_bundle, xvfb_display):
    proc = _run(_window_config(tmp_path, rig_bundle, allow=False), xvfb_display, "--seconds", "1")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "not paced by a vblank" in proc.stderr and "display.refresh_hz = 120" in proc.stderr
    assert "display.allow_refresh_mismatch = true" in proc.stderr
    end = [e for e in read_events(_session(tmp_path)) if e["kind"] == "session_end"]
    assert end and end[0]["detail"]["reason"] == "start_failed"


def test_window_target_without_a_display_says_what_to_set(tmp_path, rig_bundle):
    env = display_env("")
    env.pop("DISPLAY")
    proc = subprocess.run([sys.executable, "-m", "vpigeon.cli", "run", "--config",
                           str(_window_config(tmp_path, rig_bundle)), "--seconds", "1"],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "error: no X display: DISPLAY is not set" in proc.stderr and "hint: set DISPLAY" in proc.stderr


def _start(cfg, display):
    return subprocess.Popen([sys.executable, "-m", "vpigeon.cli", "run", "--config", str(cfg)],
                            env=display_env(display), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)


@pytest.mark.parametrize("how, reason", [("esc", "Esc pressed in the window"),
                                         ("close", "the window was closed")])
def test_esc_or_closing_the_window_ends_the_session_cleanly(tmp_path, rig_bundle, xvfb_display, how,
                                                            reason):
    cfg = _window_config(tmp_path, rig_bundle, autostart=True)
    proc = _start(cfg, xvfb_display)
    try:
        wait_socket(tmp_path / "ctl.sock", proc)
        wait_frames(tmp_path / "ctl.sock", 30)
        deadline = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < deadline:  # repeat: the first may be early
            press_key(xvfb_display, "Escape") if how == "esc" else close_windows(xvfb_display)
            time.sleep(0.3)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out.decode()[-2000:]
    end = [e for e in read_events(_session(tmp_path)) if e["kind"] == "session_end"]
    assert end and end[0]["detail"]["reason"] == reason
    assert not (tmp_path / "ctl.sock").exists()


LOST = """
    import json, sys, threading
    from controller import config
    from controller.daemon import Daemon
    from vpigeon.errors import RenderError
    daemon = Daemon(config.load(sys.argv[1]), environ={})
    try:
        daemon.run()
        error = None
    except RenderError as exc:
        error = [str(exc), exc.hint]
    print(json.dumps({"error": error, "stopped": daemon.device.link.stopped.is_set(),
                      "threads": sorted(t.name for t in threading.enumerate())}))
"""


def test_display_lost_mid_session_ends_it_safely_with_the_reason(tmp_path, rig_bundle):
    with start_xvfb("320x240x24") as server:
        cfg = _window_config(tmp_path, rig_bundle, autostart=True)
        proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(LOST), str(cfg)],
                                env=display_env(server.display), cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        try:
            wait_socket(tmp_path / "ctl.sock", proc)
            wait_frames(tmp_path / "ctl.sock", 30)
            server.proc.kill()  # the monitor / X server goes away under the running session
            server.proc.wait(timeout=10)
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err.decode()[-3000:]
    result = json.loads(out.decode().strip().splitlines()[-1])
    message, hint = result["error"]
    assert message.startswith("display lost: the connection to the X server was lost"), message
    assert "restart the daemon" in hint
    assert result["stopped"]  # the sync device got STOP: outputs low
    assert "rig loop failed" in err.decode()
    events = read_events(_session(tmp_path))
    errors = [e for e in events if e["kind"] == "error"]
    end = [e for e in events if e["kind"] == "session_end"]
    assert errors and "display lost" in errors[0]["detail"]["message"]
    assert end and end[0]["detail"]["reason"] == "fault"
    assert "log_stats" in read_meta(_session(tmp_path))  # the log was closed (its stats written)
