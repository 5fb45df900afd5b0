"""Watching on a desktop: `vpigeon preview --window` shows the bird live in a window, and
`vpigeon calibrate display|gamma --show` shows the patterns in the window target, labelled;
checked on Xvfb's own framebuffer (the root window's pixels)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from calibration.show_window import label_image
from conftest import require_egl, run_xvfb
from helpers.display import ROOT, display_env, press_key

EXAMPLE_CSV = Path(ROOT) / "docs" / "example-gamma.csv"
RIG = """
[display]
target = "window"
monitor = "0"
width_px = 320
height_px = 180
[calibration]
file = "cal.json"
screen_size_mm = [240.0, 135.0]
viewing_distance_mm = 280.0
"""


@pytest.fixture(scope="module")
def xvfb():
    with run_xvfb("320x180x24") as display:
        yield display


def _screen(display: str) -> np.ndarray:
    """(H, W, 3) uint8 of the X screen, top row first."""
    from Xlib import X
    from Xlib import display as xdisplay

    d = xdisplay.Display(display)
    try:
        root = d.screen().root
        geom = root.get_geometry()
        raw = root.get_image(0, 0, geom.width, geom.height, X.ZPixmap, 0xFFFFFFFF).data
        return np.frombuffer(raw, np.uint8).reshape(geom.height, geom.width, 4)[..., 2::-1].copy()
    finally:
        d.close()


def _until_line(proc: subprocess.Popen, text: str, timeout_s: float = 120) -> list[str]:
    lines, end = [], time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"no {text!r} in {lines}")


def test_label_is_burnt_into_the_top_left_corner():
    image = np.full((120, 200, 3), 128, np.uint8)
    out = label_image(image, "ruler\nmonitor 'x'")
    assert (out[2:20, 2:40] != 128).any() and (out[-20:, -20:] == 128).all() and (image == 128).all()


def test_preview_window_shows_the_bird_until_esc(xvfb):
    proc = subprocess.Popen([sys.executable, "-m", "vpigeon.cli", "preview", "--window", "--resolution",
                             "160x120"], env=display_env(xvfb), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _until_line(proc, "showing")
        time.sleep(1.0)
        shot = _screen(xvfb)[40:160, 40:200]  # the window: at +40+40, 160x120
        assert len(np.unique(shot.reshape(-1, 3), axis=0)) > 20  # background, bird, shading
        deadline = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < deadline:
            press_key(xvfb, "Escape")
            time.sleep(0.3)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "showed" in out


@pytest.mark.parametrize("step, extra", [
    ("display", []),  # the ruler pattern
    ("gamma", ["--measurements", str(EXAMPLE_CSV), "--verify-steps", "5"]),  # the verification wedge
])
def test_calibrate_show_puts_the_labelled_pattern_on_the_window_target(tmp_path, xvfb, step, extra):
    require_egl()
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    proc = subprocess.Popen([sys.executable, "-m", "vpigeon.cli", "calibrate", step, "--config", str(rig),
                             *extra, "--show", "--show-seconds", "4"], env=display_env(xvfb), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = _until_line(proc, "showing")
        time.sleep(1.0)
        shot = _screen(xvfb)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "on monitor :" in lines[-1]
    png = Path(lines[-1].split("showing ")[1].split(" on monitor")[0])
    from matplotlib import image as mpl_image

    from calibration.show_window import fit_image
    pattern = fit_image((mpl_image.imread(png)[..., :3] * 255).round().astype(np.uint8), (320, 180))
    assert shot.shape == pattern.shape == (180, 320, 3)
    lower = slice(60, 180)  # below the label: the pattern as rendered
    assert np.abs(shot[lower].astype(int) - pattern[lower]).max() <= 1
    assert len(np.unique(pattern[lower].reshape(-1, 3), axis=0)) >= 3  # a pattern, not a blank
    label = shot[:40, :]
    assert (label == 0).all(axis=2).sum() > 200 and (label > 200).all(axis=2).sum() > 20  # text on black
