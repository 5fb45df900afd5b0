"""The closed loop end to end: tracker and content processes, calibration, ctl, log, replay, export."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from calibration.calfile import geometry_section, update_section
from calibration.cli import main as calibrate_main
from calibration.geometry import DisplayGeometry
from controller.cli_ctl import main as ctl_main
from controller.cli_session import export_csv, export_npz
from controller.control import request
from controller.replay import replay
from controller.session_read import read_events, summarize
from conftest import require_egl
from helpers.daemon import start_daemon, stop_daemon, wait_frames, wait_socket, write_config

YAW_DEG, OFFSET_MM = 30.0, np.array([500.0, -200.0, 0.0])
CENTER_MM = (-450.0, 0.0)  # the live bird walks on the viewing side of the glass (x < 0)
TRACKER = (f"sim://circle?radius_mm=300&period_s=6&rate_hz=250&latency_ms=2&jitter_ms=0.3&center_mm=-450,0"
           f"&mocap_yaw_deg={YAW_DEG:g}&mocap_offset_mm={','.join(f'{v:g}' for v in OFFSET_MM)}")


def _mocap_of(world):
    """Where the sim's mocap frame sees a world point (its frame: yawed by 30 deg, origin at OFFSET)."""
    c, s = math.cos(math.radians(YAW_DEG)), math.sin(math.radians(YAW_DEG))
    d = np.asarray(world) - OFFSET_MM
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])


@pytest.fixture(scope="module")
def rig(tmp_path_factory, rig_bundle):
    require_egl()
    tmp = tmp_path_factory.mktemp("closedloop")
    cal = tmp / "cal.json"
    extra = f"""
[calibration]
file = "{cal}"
[tracking]
url = "{TRACKER}"
behaviour = "orient"
head_perspective = true
eye_offset_mm = [15.0, 0.0, 10.0]
"""
    cfg = write_config(tmp, rig_bundle, extra=extra)
    geometry = DisplayGeometry(screen_size_mm=(400.0, 250.0), resolution_px=(96, 64), viewing_distance_mm=300.0)
    update_section(cal, "geometry", geometry_section(geometry), "headless", (96, 64))
    return tmp, cfg, cal


def test_a_tracking_config_without_its_calibration_is_refused(rig):
    tmp, cfg, _ = rig
    proc = start_daemon(cfg, seconds=1.0)
    out = proc.communicate(timeout=120)[0].decode()  # it ends by itself
    rc = proc.returncode
    assert rc == 2 and "no tracking section" in out and "vpigeon calibrate tracking" in out


def test_calibrate_then_run_closed_loop_log_replay_and_export(rig, capsys):
    tmp, cfg, cal = rig
    world = np.array([[0.0, 0.0, 0.0], [600.0, 0.0, 0.0], [0.0, 400.0, 0.0], [300.0, 300.0, 150.0]])
    points = tmp / "points.csv"
    points.write_text("mocap_x,mocap_y,mocap_z,world_x_mm,world_y_mm,world_z_mm\n" + "".join(
        ",".join(f"{v:.6f}" for v in (*_mocap_of(w), *w)) + "\n" for w in world))
    assert calibrate_main(["calibrate", "tracking", "--config", str(cfg), "--points", str(points)]) == 0
    assert "residual rms 0.00 mm" in capsys.readouterr().out

    proc = start_daemon(cfg)
    sock = tmp / "ctl.sock"
    try:
        wait_socket(sock, proc)
        assert request(sock, "start", mode="generate", seed=7)["ok"]
        wait_frames(sock, 60)
        assert ctl_main(["ctl", "--json", "--socket", str(sock), "mode", "closedloop", "--behaviour", "approach"]) == 0
        reply = json.loads(capsys.readouterr().out)
        assert reply["behaviour"] == "approach"
        st = wait_frames(sock, reply["frame"] + 240)
        assert st["mode"] == "closedloop"
        bad = request(sock, "mode", mode="closedloop", behaviour="moonwalk")
        assert not bad["ok"] and "moonwalk" in bad["error"]
        assert request(sock, "mode", mode="generate", seed=2)["ok"]
        wait_frames(sock, st["frame"] + 60)
        session = request(sock, "stop")["session"]
    finally:
        rc, out = stop_daemon(proc)
    assert rc == 0, out

    result = replay(session)
    assert result.ok, result
    s = summarize(session)
    c = s["closed_loop"]
    assert c["frames"] > 200 and c["states"].get("tracking", 0) > 200
    assert c["tracker"]["accepted"] > 0 and c["tracker"]["rejected_jump"] == 0
    assert c["receive_to_present"]["n"] > 0
    assert c["device_to_present"]["p50_us"] >= c["receive_to_present"]["p50_us"] >= c["read_to_present"]["p50_us"]
    modes = [e["detail"] for e in read_events(session) if e["kind"] == "mode"]
    assert [m.get("behaviour") for m in modes] == [None, "approach", None]

    data = np.load(export_npz(session, tmp / "s.npz"))
    closed = data["track_track_state"] >= 0
    assert closed.sum() == c["frames"] and data["mode"][closed].tolist() == [4] * int(closed.sum())
    tracking = data["track_track_state"] == 1
    radius = np.hypot(data["track_live_x_mm"][tracking] - CENTER_MM[0], data["track_live_y_mm"][tracking])
    assert np.all(np.abs(radius - 300.0) < 1e-6)  # mapped back to the world frame by the calibration
    assert np.all(np.isnan(data["track_live_x_mm"][~closed]))
    eyes = np.stack([data[f"track_eye_{a}_mm"][tracking] for a in "xyz"], axis=1)
    heading = np.arctan2(2 * data["track_live_qw"][tracking] * data["track_live_qz"][tracking],
                         1 - 2 * data["track_live_qz"][tracking] ** 2)  # the sim's bird only yaws
    expect = np.stack([data["track_live_x_mm"][tracking] + 15.0 * np.cos(heading),
                       data["track_live_y_mm"][tracking] + 15.0 * np.sin(heading),
                       data["track_live_z_mm"][tracking] + 10.0], axis=1)
    assert np.allclose(eyes, expect, atol=1e-6)  # the camera followed its head (and replay recomputed it)
    header = export_csv(session, tmp / "s.csv").read_text().splitlines()[0].split(",")
    assert "live_x_mm" in header and "sample_receive_ns" in header
