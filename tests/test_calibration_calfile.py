"""The calibration file: versioned sections, monitor/resolution checks, load_for_display."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.calfile import (
    VERSION, geometry_section, load_for_display, read_calibration, update_section, write_calibration,
)
from calibration.gamma_csv import fit_measurements
from calibration.geometry import DisplayGeometry, camera_matrices
from calibration.latency_result import LatencyCalibration
from calibration.robust import robust_stats
from vpigeon.errors import CalibrationError

GEOM = DisplayGeometry((527.0, 296.5), (1920, 1080), 350.0, eye_offset_mm=(10.0, -20.0))
MONITOR, RES = "ASUS VG248 #A1", (1920, 1080)


def _gamma():
    x = np.linspace(0.0, 1.0, 9)
    return fit_measurements({"gray": (x, 0.3 + 100.0 * x ** 2.2)})


def _latency():
    rng = np.random.default_rng(1)
    stats = robust_stats(8000.0 + rng.normal(0, 100, 50))
    return LatencyCalibration(stats, stats, None, 50, 50, 0, 120.0, 6, "sim://", 40.0)


@pytest.fixture
def calfile(tmp_path):
    path = tmp_path / "rig" / "cal.json"
    update_section(path, "geometry", geometry_section(GEOM), MONITOR, RES)
    return path


def test_sections_accumulate_and_load_for_display_applies_them(calfile):
    gamma = _gamma()
    update_section(calfile, "gamma", gamma.to_dict(), MONITOR, RES)
    update_section(calfile, "latency", _latency().to_dict(), MONITOR, RES)
    doc = read_calibration(calfile)
    assert doc["format"] == "vpigeon-calibration" and doc["version"] == VERSION
    assert {"geometry", "gamma", "latency", "created_utc", "updated_utc"} <= set(doc)
    assert doc["monitor"]["name"] == MONITOR and doc["resolution_px"] == list(RES)
    cal = load_for_display(calfile, MONITOR, RES)
    view, proj = camera_matrices(GEOM)
    np.testing.assert_array_equal(cal.view, view)
    np.testing.assert_array_equal(cal.proj, proj)
    assert cal.view.dtype == np.float32 and cal.gamma_lut.dtype == np.float32
    np.testing.assert_array_equal(cal.gamma_lut, gamma.shader_lut)
    assert cal.gamma_calibrated and cal.matches_display
    assert cal.display_latency_ms == pytest.approx(8.0, abs=0.1)
    assert cal.record["monitor"]["name"] == MONITOR  # the session log carries the whole file
    json.dumps(cal.record)
    with pytest.raises(AttributeError):
        cal.view = None  # frozen


def test_without_gamma_the_lut_is_identity_and_flagged(calfile):
    cal = load_for_display(calfile, MONITOR, RES)
    assert not cal.gamma_calibrated and cal.latency is None
    np.testing.assert_allclose(cal.gamma_lut, np.linspace(0, 1, cal.gamma_lut.size))
    with pytest.raises(CalibrationError, match="no 'gamma' section") as err:
        load_for_display(calfile, MONITOR, RES, require=("geometry", "gamma"))
    assert "calibrate gamma" in err.value.hint


@pytest.mark.parametrize("monitor, res, match", [
    ("DELL P2419H", RES, "made for monitor 'ASUS VG248 #A1', not 'DELL P2419H'"),
    (MONITOR, (1280, 720), "resolution 1920x1080, not 1280x720"),
])
def test_a_calibration_for_another_display_is_refused_unless_overridden(calfile, monitor, res, match, caplog):
    with pytest.raises(CalibrationError, match=match) as err:
        load_for_display(calfile, monitor, res)
    assert str(calfile) in str(err.value)
    assert "--allow-calibration-mismatch" in err.value.hint and "allow_mismatch" in err.value.hint
    cal = load_for_display(calfile, monitor, res, allow_mismatch=True)
    assert not cal.matches_display
    assert any("allow_mismatch" in r.message for r in caplog.records)


def test_updating_a_file_of_another_monitor_is_refused(calfile):
    with pytest.raises(CalibrationError, match="made for monitor"):
        update_section(calfile, "gamma", _gamma().to_dict(), "other", RES)
    doc = update_section(calfile, "gamma", _gamma().to_dict(), "other", RES, allow_mismatch=True)
    assert doc["monitor"]["name"] == "other" and "geometry" not in doc  # started afresh


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.update(version=VERSION + 1), "version 2 is not supported"),
    (lambda d: d.update(format="something-else"), "not a vpigeon calibration file"),
    (lambda d: d.pop("monitor"), "monitor.name"),
    (lambda d: d.update(resolution_px=[1920]), "resolution_px"),
    (lambda d: d["geometry"].pop("screen_size_mm"), "screen_size_mm"),
])
def test_bad_files_are_refused_with_the_key(calfile, mutate, match):
    doc = json.loads(calfile.read_text())
    mutate(doc)
    write_calibration(calfile, doc)
    with pytest.raises(CalibrationError, match=match):
        load_for_display(calfile, MONITOR, RES)


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(CalibrationError, match="not found"):
        load_for_display(tmp_path / "none.json", MONITOR, RES)
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(CalibrationError, match="not JSON"):
        read_calibration(bad)


def test_unknown_section_and_nameless_monitor(tmp_path):
    with pytest.raises(CalibrationError, match="unknown section"):
        update_section(tmp_path / "c.json", "colour", {}, MONITOR, RES)
    with pytest.raises(CalibrationError, match="needs a name"):
        update_section(tmp_path / "c.json", "gamma", {}, "  ", RES)


def test_write_is_atomic_no_temporary_left(calfile):
    write_calibration(calfile, read_calibration(calfile))
    assert sorted(p.name for p in calfile.parent.iterdir()) == ["cal.json"]


def test_calibration_never_imports_model_export():
    """The online calibration side must not pull in the training code (ARCHITECTURE import rule)."""
    import subprocess
    import sys

    code = (
        "import pkgutil, importlib, sys, calibration\n"
        "for m in pkgutil.walk_packages(calibration.__path__, 'calibration.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = [m for m in sys.modules if m == 'model_export' or m.startswith('model_export.')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_monitor_identity_rule_matches_what_the_rig_passes(tmp_path):
    """Configured name wins; else the window target's reported name; else 'headless' (the rig's default)."""
    from types import SimpleNamespace

    from calibration.calfile import display_identity

    window = SimpleNamespace(monitor=SimpleNamespace(name="DELL P2419H"))
    assert display_identity(window, "LAB-3") == "LAB-3"
    assert display_identity(window, "") == display_identity(window, "1") == "DELL P2419H"
    assert display_identity(None, "") == "headless" and display_identity(None, "2") == "2"
    path = tmp_path / "c.json"
    update_section(path, "geometry", geometry_section(GEOM), "headless", RES)
    assert load_for_display(path, "", RES).matches_display  # rig default: headless, display.monitor = ""
    update_section(path, "geometry", geometry_section(GEOM), "DELL P2419H", RES, allow_mismatch=True)
    assert load_for_display(path, "", RES, target=window).matches_display
    with pytest.raises(CalibrationError, match="not 'headless'"):
        load_for_display(path, "", RES)  # a window rig that does not say which monitor it opened


def test_non_finite_values_are_stored_as_null_never_as_nan(tmp_path):
    rng = np.random.default_rng(2)
    stats = robust_stats(8000.0 + rng.normal(0, 100, 20))
    no_clock = LatencyCalibration(stats, None, None, 20, 20, 0, 120.0, 6, "serial:///dev/x")  # uncertainty NaN
    path = tmp_path / "c.json"
    update_section(path, "latency", no_clock.to_dict(), MONITOR, RES)
    text = path.read_text()
    assert "NaN" not in text and json.loads(text)["latency"]["clock_uncertainty_us"] is None
    assert np.isnan(LatencyCalibration.from_dict(json.loads(text)["latency"]).clock_uncertainty_us)
    with pytest.raises(CalibrationError, match="not a finite number"):
        write_calibration(path, {**read_calibration(path), "clock": {"offset_us": float("inf")}})
