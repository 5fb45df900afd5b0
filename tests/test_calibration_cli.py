"""`vpigeon calibrate ...` end to end: a rig config, the sim:// device and headless rendering."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from calibration.calfile import load_for_display
from conftest import require_egl
from vpigeon import cli

EXAMPLE_CSV = Path(__file__).resolve().parents[1] / "docs" / "example-gamma.csv"

RIG_TOML = """
[display]
width_px = 320
height_px = 180
refresh_hz = 100.0
monitor = "LAB-MONITOR-3"

[render]
photodiode_size_px = 16

[sync]
url = "sim://?display_latency_us=15000&display_jitter_us=200&seed=2"

[calibration]
file = "cal/rig3.json"
screen_size_mm = [240.0, 135.0]
viewing_distance_mm = 280.0
eye_offset_mm = [0.0, -20.0]
screen_center_mm = [0.0, 0.0, 120.0]
"""


@pytest.fixture
def rig(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(RIG_TOML)
    return path


def _screen_points(cal_file):
    from calibration.geometry import DisplayGeometry
    from calibration.tracking import screen_points_mm
    geometry = DisplayGeometry.from_dict(json.loads(cal_file.read_text())["geometry"])
    return {k: v.tolist() for k, v in screen_points_mm(geometry).items()}


def run(capsys, *argv):
    code = cli.main(["calibrate", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_all_steps_fill_one_file_that_the_rig_can_load(rig, capsys):
    require_egl()
    code, out, err = run(capsys, "display", "--config", rig)
    assert code == 0, err
    wide, tall = (int(v) for v in re.search(r"bars are (\d+) px wide .* and (\d+) px tall", out).groups())
    assert abs(wide - 133.3) <= 1 and abs(tall - 133.3) <= 1  # 240 mm / 320 px: 1.333 px/mm
    cal_file = rig.parent / "cal" / "rig3.json"
    assert (rig.parent / "cal" / "rig3.pattern.png").stat().st_size > 0
    code, out, err = run(capsys, "gamma", "--config", rig, "--measurements", EXAMPLE_CSV, "--verify-steps", "5")
    assert code == 0, err
    assert "gray: gamma 2.3" in out and "max error" in out
    code, out, err = run(capsys, "latency", "--config", rig, "--frames", 160, "--flash-every", 4)
    assert code == 0, err
    assert "40 of 40 flashes seen at 100 Hz" in out
    code, out, err = run(capsys, "clock", "--config", rig, "--seconds", 0.5)
    assert code == 0, err
    assert "offset (device - host)" in out
    points = rig.parent / "points.csv"  # a marker on three screen corners and the centre; mocap = world + 10 mm
    points.write_text("screen_point,mocap_x,mocap_y,mocap_z\n" + "".join(
        f"{name},{x + 10},{y},{z}\n" for name, (x, y, z) in _screen_points(cal_file).items() if name != "top-left"))
    code, out, err = run(capsys, "tracking", "--config", rig, "--points", points)
    assert code == 0, err
    assert "residual rms 0.00 mm" in out
    code, out, err = run(capsys, "show", "--config", rig)
    assert code == 0 and "LAB-MONITOR-3" in out and "not measured" not in out
    assert "mocap -> world transform from 4 points" in out
    cal = load_for_display(cal_file, "LAB-MONITOR-3", (320, 180), require=("geometry", "gamma", "latency"))
    assert cal.display_latency_ms == pytest.approx(15.0, abs=0.5)
    doc = json.loads(cal_file.read_text())
    assert doc["geometry"]["viewing_distance_mm"] == 280.0 and doc["clock"]["samples"] >= 1


def test_a_second_monitor_is_refused_and_the_override_restarts_the_file(rig, capsys, tmp_path):
    require_egl()
    assert run(capsys, "display", "--config", rig)[0] == 0
    code, _, err = run(capsys, "display", "--config", rig, "--monitor", "OTHER", "--resolution", "640x360")
    assert code == 2
    assert "made for monitor 'LAB-MONITOR-3', not 'OTHER'" in err and "--allow-calibration-mismatch" in err
    code, _, err = run(capsys, "display", "--config", rig, "--monitor", "OTHER", "--resolution", "640x360",
                       "--allow-calibration-mismatch")
    assert code == 0, err
    assert load_for_display(rig.parent / "cal" / "rig3.json", "OTHER", (640, 360)).matches_display


def test_missing_geometry_inputs_and_bad_config_values_name_the_key(tmp_path, capsys):
    code, _, err = run(capsys, "display", "--cal", tmp_path / "c.json", "--monitor", "m")
    assert code == 2 and "screen_size_mm is not given" in err and "--screen-mm" in err
    bad = tmp_path / "bad.toml"
    bad.write_text('[calibration]\nscreen_size_mm = [1, "x"]\nviewing_distance_mm = 300\n')
    code, _, err = run(capsys, "display", "--config", bad, "--cal", tmp_path / "c.json")
    assert code == 2 and "calibration.screen_size_mm" in err
    bad.write_text('[calibration]\nscreen_size_mm = [400, 300]\nviewing_distance = 300\n')
    code, _, err = run(capsys, "display", "--config", bad, "--cal", tmp_path / "c.json")
    assert code == 2 and "unknown key calibration.viewing_distance" in err


def test_gamma_with_too_few_points_is_a_clear_error(tmp_path, capsys):
    csv = tmp_path / "few.csv"
    csv.write_text("channel,level,luminance_cd_m2\ngray,0,0.3\ngray,0.5,20\ngray,1,100\n")
    code, _, err = run(capsys, "gamma", "--measurements", csv, "--cal", tmp_path / "c.json", "--monitor", "m")
    assert code == 2 and "only 3 distinct drive level(s)" in err and "hint:" in err
    assert not (tmp_path / "c.json").exists()


def test_patches_template_filled_by_a_simulated_photometer_fits_back(tmp_path, capsys):
    """--write-patches -> 'measure' each PNG with a gamma-2.4 display -> --measurements recovers gamma 2.4."""
    import numpy as np
    from matplotlib import image as mpl_image

    patches = tmp_path / "patches"
    code, out, err = run(capsys, "gamma", "--write-patches", patches, "--resolution", "32x16", "--monitor", "m")
    assert code == 0, err
    rows = (patches / "measurements.csv").read_text().splitlines()
    assert rows[0] == "channel,level,luminance_cd_m2" and len(rows) == 1 + 17 + 3 * 9
    share = {"gray": 1.0, "r": 0.25, "g": 0.65, "b": 0.10}
    filled = [rows[0]]
    for row in rows[1:]:
        channel, level, _ = row.split(",")
        name = f"{channel}_{round(float(level) * 255):03d}.png"
        drive = mpl_image.imread(patches / name)[8, 16, :3].max()  # what the screen is driven with
        filled.append(f"{row}{0.2 * share[channel] + 150.0 * share[channel] * drive ** 2.4:.4f}")
    (patches / "measurements.csv").write_text("\n".join(filled) + "\n")
    code, out, err = run(capsys, "gamma", "--measurements", patches / "measurements.csv", "--model", "gamma",
                         "--cal", tmp_path / "c.json", "--monitor", "m", "--resolution", "32x16")
    assert code == 0, err
    assert float(re.search(r"gray: gamma ([0-9.]+)", out).group(1)) == pytest.approx(2.4, abs=0.01)
    assert np.isfinite(json.loads((tmp_path / "c.json").read_text())["gamma"]["channels"]["r"]["gamma"])
