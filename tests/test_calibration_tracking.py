"""``vpigeon calibrate tracking``: the Kabsch fit of the mocap -> world transform, its residuals, its file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.cli import main as calibrate_main
from calibration.tracking import fit_rigid, load_tracking, read_points
from controller.tracking.poses import rotmat_from_quat
from vpigeon.errors import CalibrationError


def _transform(seed=0):
    rng = np.random.default_rng(seed)
    q = rng.standard_normal(4)
    return rotmat_from_quat(q / np.linalg.norm(q)), rng.uniform(-1000, 1000, 3)


def test_fit_recovers_a_known_transform_exactly():
    R, t = _transform()
    world = np.random.default_rng(1).uniform(-500, 500, (6, 3))
    fit = fit_rigid((world - t) @ R, world)  # mocap = R^T (world - t)
    assert np.allclose(fit.rotation, R, atol=1e-12) and np.allclose(fit.translation_mm, t, atol=1e-9)
    assert fit.residuals_mm.max() < 1e-9 and np.linalg.det(fit.rotation) == pytest.approx(1.0)


def test_fit_with_noise_reports_residuals_of_that_size_and_never_a_reflection():
    R, t = _transform(2)
    rng = np.random.default_rng(3)
    world = rng.uniform(-500, 500, (8, 3))
    mocap = (world - t) @ R + rng.normal(0, 1.0, (8, 3))  # 1 mm marker noise
    fit = fit_rigid(mocap, world)
    assert 0.3 < fit.rms_mm < 2.0 and np.linalg.det(fit.rotation) > 0
    mirrored = mocap * np.array([1.0, 1.0, -1.0])  # a left-handed mocap frame: the fit must not reflect
    bad = fit_rigid(mirrored, world)
    assert np.linalg.det(bad.rotation) > 0 and bad.residuals_mm.max() > 50


@pytest.mark.parametrize("mocap, words", [
    (np.zeros((2, 3)), "N >= 3"),
    (np.array([[0.0, 0, 0], [100, 0, 0], [200, 0, 0]]), "on one line"),
    (np.array([[0.0, 0, 0], [100, 0, 0], [np.nan, 1, 0]]), "not a finite number"),
])
def test_fit_refuses_points_that_cannot_fix_a_rotation(mocap, words):
    with pytest.raises(CalibrationError, match=words):
        fit_rigid(mocap, mocap)


def _cli(tmp_path, rows, *extra):
    points = tmp_path / "points.csv"
    points.write_text("mocap_x,mocap_y,mocap_z,world_x_mm,world_y_mm,world_z_mm\n"
                      + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return calibrate_main(["calibrate", "tracking", "--cal", str(tmp_path / "cal.json"), "--points",
                           str(points), *extra])


def test_cli_stores_the_section_that_the_rig_loads(tmp_path, capsys):
    # mocap in metres, its frame shifted by (100, 50, 0) mm
    rows = [(0.0, 0.0, 0.0, 100, 50, 0), (0.5, 0.0, 0.0, 600, 50, 0), (0.0, 0.4, 0.0, 100, 450, 0),
            (0.2, 0.2, 0.1, 300, 250, 100)]
    assert _cli(tmp_path, rows, "--mocap-units", "m") == 0
    out = capsys.readouterr().out
    assert "point 4: world [300.0, 250.0, 100.0] mm, residual 0.00 mm" in out
    R, t = load_tracking(tmp_path / "cal.json")
    assert np.allclose(R, np.eye(3)) and np.allclose(t, [100, 50, 0])
    section = json.loads((tmp_path / "cal.json").read_text())["tracking"]
    assert section["points"] == 4 and section["mocap_units"] == "m" and len(section["residuals_mm"]) == 4


def test_cli_refuses_a_fit_with_a_point_far_off_and_says_which(tmp_path, capsys):
    rows = [(0, 0, 0, 0, 0, 0), (500, 0, 0, 500, 0, 0), (0, 400, 0, 0, 400, 0), (200, 200, 100, 200, 260, 100)]
    with pytest.raises(CalibrationError, match="point 4 is .* mm off the fit") as info:
        _cli(tmp_path, rows)
    assert "--mocap-units" in info.value.hint and not (tmp_path / "cal.json").exists()


def test_points_file_errors_name_the_line(tmp_path):
    bad = tmp_path / "p.csv"
    bad.write_text("mocap_x,mocap_y,mocap_z,world_x_mm,world_y_mm,world_z_mm\n1,2,3,4,5,6\n1,2,x,4,5,6\n")
    with pytest.raises(CalibrationError, match="line 3"):
        read_points(bad)
    named = tmp_path / "n.csv"
    named.write_text("screen_point,mocap_x,mocap_y,mocap_z\ncenter,0,0,0\n")
    with pytest.raises(CalibrationError, match="need the geometry section"):
        read_points(named)


def test_a_rig_with_tracking_but_no_tracking_calibration_is_refused_unless_allowed(tmp_path):
    from controller import config
    from controller.parts import tracking_transform
    cfg = config.from_dict({"tracking": {"url": "sim://circle"}})
    with pytest.raises(CalibrationError, match="no tracking section") as info:
        tracking_transform(cfg)
    assert "calibrate tracking" in info.value.hint and "allow_uncalibrated" in info.value.hint
    allowed = config.from_dict({"tracking": {"url": "sim://circle", "allow_uncalibrated": True}})
    assert tracking_transform(allowed)["calibrated"] is False
