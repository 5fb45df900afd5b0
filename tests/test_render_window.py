"""Window target under Xvfb: monitor listing and selection, fullscreen size, present, read-back."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from controller.interfaces import RenderTarget
from controller.render.poses import standing_pose
from controller.render.scene import RenderSettings
from controller.render.window import MonitorInfo, WindowTarget, list_monitors, select_monitor
from conftest import require_program
from vpigeon.errors import RenderError

MONITORS = [MonitorInfo(0, "DP-1 Dell", (1920, 1080), 144, (530, 300), (0, 0)),
            MonitorInfo(1, "HDMI-1 ViewPixx", (1920, 1080), 120, (520, 290), (1920, 0)),
            MonitorInfo(2, "HDMI-2 ViewPixx", (1920, 1080), 120, (520, 290), (3840, 0))]


@pytest.fixture(scope="module")
def xvfb_display():
    xvfb = require_program("Xvfb", "apt-get install -y xvfb")
    proc = subprocess.Popen([xvfb, "-displayfd", "1", "-screen", "0", "640x480x24", "-nolisten",
                             "tcp"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    number = proc.stdout.readline().decode().strip()
    if not number:
        proc.kill()
        pytest.fail("Xvfb did not report its display number")
    yield f":{number}"
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture
def display(xvfb_display, monkeypatch):
    import glfw

    monkeypatch.setenv("DISPLAY", xvfb_display)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    yield xvfb_display
    glfw.terminate()


def test_select_monitor_by_index_name_and_substring():
    assert select_monitor(MONITORS, 1).name == "HDMI-1 ViewPixx"
    assert select_monitor(MONITORS, "2").index == 2
    assert select_monitor(MONITORS, "dell").index == 0
    assert select_monitor(MONITORS, "HDMI-2 ViewPixx").index == 2


@pytest.mark.parametrize("choice, words", [(5, "index 5 not found"), ("LG", "not found"),
                                           ("viewpixx", "ambiguous")])
def test_select_monitor_errors_list_the_available_monitors(choice, words):
    with pytest.raises(RenderError, match=words) as info:
        select_monitor(MONITORS, choice)
    assert "'DP-1 Dell' 1920x1080 @ 144 Hz" in str(info.value)


def test_list_monitors_reports_the_xvfb_screen(display):
    monitors = list_monitors()
    assert len(monitors) >= 1
    assert monitors[0].index == 0 and monitors[0].size_px == (640, 480)
    assert isinstance(monitors[0].name, str) and monitors[0].name


def test_fullscreen_window_draws_presents_and_reads_back(display):
    name = list_monitors()[0].name
    target = WindowTarget(name, RenderSettings(photodiode_size_px=20, samples=0))
    try:
        assert isinstance(target, RenderTarget)
        assert target.size_px == (640, 480)
        stamps = []
        for k in range(4):
            target.draw(*standing_pose(), k % 2 == 1)
            stamps.append(target.present())
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        img = target.read_pixels()
        assert img.shape == (480, 640, 3)
        assert np.all(img[-20:, -20:] == 255)          # bottom-right patch, last frame on
        assert np.any(np.abs(img.astype(int) - img[0, 0].astype(int)) > 10)   # the bird
        target.draw_blank(False)
        target.present()
        assert np.all(target.read_pixels()[-20:, -20:] == 0)
    finally:
        target.close()


def test_unknown_monitor_name_lists_the_available_ones(display):
    with pytest.raises(RenderError, match="not found; available: 0: "):
        WindowTarget("no-such-monitor")
