"""Daemon with a calibration file and with faults: refusals end in a safe state; unplug is logged."""

from __future__ import annotations

import pytest

from controller import config
from controller.daemon import Daemon
from controller.session_read import read_events, read_meta, summarize
from test_daemon_helpers import require_egl, rig_bundle, write_config  # noqa: F401
from vpigeon.errors import CalibrationError, DeviceError


def _calibration(tmp_path, resolution=(96, 64)):
    from calibration.calfile import geometry_section, new_calibration, update_section, write_calibration
    from calibration.geometry import DisplayGeometry
    path = tmp_path / "cal.toml"
    write_calibration(path, new_calibration("TestMonitor", resolution))
    geom = DisplayGeometry((100.0, 66.7), resolution, 300.0)
    update_section(path, "geometry", geometry_section(geom), "TestMonitor", resolution)
    return path


def _session(tmp_path):
    (path,) = sorted((tmp_path / "sessions").glob("*.sqlite"))
    return path


def test_calibration_is_applied_and_logged(tmp_path, rig_bundle):
    require_egl()
    cal = _calibration(tmp_path)
    base = _table(config.load(write_config(tmp_path, rig_bundle)))
    base["display"]["monitor"] = "TestMonitor"
    base["calibration"] = {"file": str(cal)}
    assert Daemon(config.from_dict(base), seconds=0.25, environ={}).run() == 0
    meta = read_meta(_session(tmp_path))
    assert meta["calibration"]["file"] == str(cal) and meta["calibration"]["matches_display"]
    assert meta["calibration"]["record"]["monitor"]["name"] == "TestMonitor"


def test_calibration_for_another_resolution_is_refused_then_overridden(tmp_path, rig_bundle):
    require_egl()
    cal = _calibration(tmp_path, resolution=(1920, 1080))
    base = _table(config.load(write_config(tmp_path, rig_bundle)))
    base["display"]["monitor"] = "TestMonitor"
    base["calibration"] = {"file": str(cal)}
    with pytest.raises(CalibrationError):
        Daemon(config.from_dict(base), seconds=0.25, environ={}).run()
    assert not (tmp_path / "ctl.sock").exists()  # nothing left open
    base["calibration"]["allow_mismatch"] = True
    assert Daemon(config.from_dict(base), seconds=0.25, environ={}).run() == 0
    assert read_meta(_session(tmp_path))["calibration"]["matches_display"] is False


def test_missing_device_is_a_clear_error(tmp_path, rig_bundle):
    require_egl()
    base = _table(config.load(write_config(tmp_path, rig_bundle)))
    base["sync"]["url"] = "serial:///dev/nonexistent-vpigeon"
    with pytest.raises(DeviceError) as err:
        Daemon(config.from_dict(base), seconds=0.25, environ={}).run()
    assert "nonexistent-vpigeon" in str(err.value) and err.value.hint


def test_unplug_mid_run_is_logged_and_the_loop_keeps_running(tmp_path, rig_bundle):
    require_egl()
    base = _table(config.load(write_config(tmp_path, rig_bundle)))
    base["sync"]["url"] = "sim://?disconnect_after=150&reconnect_ms=300&seed=2"
    assert Daemon(config.from_dict(base), seconds=2.0, environ={}).run() == 0
    path = _session(tmp_path)
    kinds = [e["kind"] for e in read_events(path)]
    assert "device_disconnect" in kinds and "device_connect" in kinds
    assert kinds.index("device_disconnect") < kinds.index("device_connect")
    s = summarize(path)
    assert s["frames"] == 240
    assert s["sync"]["missing_acks"] >= 0.3 * 120 * 0.8  # ~0.3 s unplugged: those frames have no ACK
    assert s["sync"]["acked"] > 120


def _table(cfg) -> dict:
    d = cfg.as_dict()
    d.pop("source")
    d["calibration"] = {k: v for k, v in d["calibration"].items() if k != "extra"}
    return {s: {k: ("" if v is None else v) for k, v in vals.items()} for s, vals in d.items()}
