"""Daemon with a calibration file and with faults: refusals end in a safe state; unplug is logged."""

from __future__ import annotations

import pytest

from controller import config
from controller.daemon import Daemon
from controller.session_read import read_events, read_meta, summarize
from conftest import require_egl
from helpers.daemon import write_config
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


def test_missing_device_is_a_clear_error_when_required(tmp_path, rig_bundle):
    require_egl()
    base = _table(config.load(write_config(tmp_path, rig_bundle)))
    base["sync"]["url"] = "serial:///dev/nonexistent-vpigeon"
    base["sync"]["connect_timeout_s"] = 0.5
    base["sync"]["require_device"] = True  # (by default the daemon runs without it: test_daemon_no_device)
    with pytest.raises(DeviceError) as err:
        Daemon(config.from_dict(base), seconds=0.25, environ={}).run()
    assert "nonexistent-vpigeon" in str(err.value) and err.value.hint


def test_unplug_mid_run_is_logged_and_the_loop_keeps_running(tmp_path, rig_bundle):
    require_egl()
    base = _table(config.load(write_config(tmp_path, rig_bundle)))
    base["sync"]["url"] = "sim://?disconnect_after=100&reconnect_ms=200&seed=2"
    assert Daemon(config.from_dict(base), seconds=3.0, environ={}).run() == 0
    path = _session(tmp_path)
    events = read_events(path)
    kinds = [e["kind"] for e in events]
    assert "device_disconnect" in kinds and "device_connect" in kinds, kinds
    lost = kinds.index("device_disconnect")
    assert "device_connect" in kinds[lost:]  # back after the unplug
    assert events[lost]["frame_id"] is not None  # the event names the first frame it affected
    s = summarize(path)
    assert s["frames"] == 360  # the loop ran its 3 s through the unplug
    assert s["sync"]["missing_acks"] > 0  # frames sent while unplugged have no ACK: sync gaps
    assert s["sync"]["acked"] > 0
    assert read_meta(path)["device_counters"]["reconnects"] >= 1


def _table(cfg) -> dict:
    d = cfg.as_dict()
    d.pop("source")
    d["calibration"] = {k: v for k, v in d["calibration"].items() if k != "extra"}
    return {s: {k: ("" if v is None else v) for k, v in vals.items()} if isinstance(vals, dict) else vals
            for s, vals in d.items()}  # [[behaviour]] is a list of tables


def test_render_fault_mid_session_ends_in_a_safe_state(tmp_path, rig_bundle, monkeypatch):
    require_egl()
    import controller.daemon as daemon_mod
    from vpigeon.errors import RenderError
    real_open = daemon_mod.open_target

    class FailingTarget:
        """The real headless target, losing its context at the 50th draw."""

        def __init__(self, inner):
            self.inner, self.draws = inner, 0

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def _count(self):
            self.draws += 1
            if self.draws == 20:
                raise RenderError("GL context lost (injected)")

        def draw(self, pos, rot, patch):  # the serial loop (render_ahead = 0)
            self._count()
            self.inner.draw(pos, rot, patch)

        def render_slot(self, slot, pos, rot, blank):  # the render-ahead ring
            self._count()
            self.inner.render_slot(slot, pos, rot, blank)

    monkeypatch.setattr(daemon_mod, "open_target", lambda cfg, clock: FailingTarget(real_open(cfg, clock)))
    cfg = config.load(write_config(tmp_path, rig_bundle))
    daemon = Daemon(cfg, seconds=10.0, environ={})
    with pytest.raises(RenderError, match="injected"):
        daemon.run()
    assert daemon.device.link.stopped.is_set()  # device STOP: outputs low
    assert not (tmp_path / "ctl.sock").exists()
    events = read_events(_session(tmp_path))
    err = [e for e in events if e["kind"] == "error"]
    end = [e for e in events if e["kind"] == "session_end"]
    assert err and "injected" in err[0]["detail"]["message"]
    assert end and end[0]["detail"]["reason"] == "fault"
    assert read_meta(_session(tmp_path))["log_stats"]["ring_overruns"] == 0


def test_unwritable_log_dir_fails_the_autostart_with_exit_2(tmp_path, rig_bundle, capsys):
    require_egl()
    base = _table(config.load(write_config(tmp_path, rig_bundle)))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    base["session"]["log_dir"] = str(blocker / "sessions")  # a directory below a file
    assert Daemon(config.from_dict(base), seconds=0.5, environ={}).run() == 2
    err = capsys.readouterr().err
    assert "session log" in err and "session.log_dir" in err
    assert not (tmp_path / "ctl.sock").exists()
