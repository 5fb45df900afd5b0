"""Window target under Xvfb: monitor listing and selection, fullscreen size, present, read-back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from controller.render.window import MonitorInfo, select_monitor
from conftest import run_xvfb
from vpigeon.errors import RenderError

MONITORS = [MonitorInfo(0, "DP-1 Dell", (1920, 1080), 144, (530, 300), (0, 0)),
            MonitorInfo(1, "HDMI-1 ViewPixx", (1920, 1080), 120, (520, 290), (1920, 0)),
            MonitorInfo(2, "HDMI-2 ViewPixx", (1920, 1080), 120, (520, 290), (3840, 0))]


@pytest.fixture(scope="module")
def xvfb_display():
    with run_xvfb("640x480x24") as display:
        yield display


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


def _run_isolated(display: str, code: str) -> str:
    """Run ``code`` in a fresh interpreter on ``display``; return its stdout.

    The window target runs in its own process, as on the rig: one process
    holds either a GLX window or a headless EGL context (Mesa refuses a GLX
    make-current after an EGL context was current in the same thread).
    """
    env = dict(os.environ, DISPLAY=display)
    env.pop("WAYLAND_DISPLAY", None)
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_list_monitors_reports_the_xvfb_screen(xvfb_display):
    out = _run_isolated(xvfb_display, """
        import json
        from controller.render.window import list_monitors
        print(json.dumps([[m.index, m.name, list(m.size_px), m.refresh_hz] for m in list_monitors()]))
    """)
    monitors = json.loads(out)
    assert len(monitors) >= 1
    index, name, size, _ = monitors[0]
    assert index == 0 and size == [640, 480] and name


WINDOW_SCRIPT = """
    import json
    import numpy as np
    from controller.interfaces import RenderTarget
    from controller.render.poses import standing_pose
    from controller.render.scene import RenderSettings
    from controller.render.window import WindowTarget, list_monitors

    target = WindowTarget(list_monitors()[0].name, RenderSettings(photodiode_size_px=20, samples=0))
    stamps = []
    for k in range(4):
        target.draw(*standing_pose(), k % 2 == 1)
        stamps.append(target.present())
    img = target.read_pixels()
    target.draw_blank(False)
    target.present()
    blank = target.read_pixels()
    print(json.dumps({
        "protocol": isinstance(target, RenderTarget), "size": list(target.size_px),
        "stamps": stamps, "shape": list(img.shape),
        "patch_on": bool(np.all(img[-20:, -20:] == 255)),
        "bird": bool(np.any(np.abs(img.astype(int) - img[0, 0].astype(int)) > 10)),
        "patch_off": bool(np.all(blank[-20:, -20:] == 0)),
    }))
    target.close()
"""


def test_fullscreen_window_draws_presents_and_reads_back(xvfb_display):
    result = json.loads(_run_isolated(xvfb_display, WINDOW_SCRIPT))
    assert result["protocol"] and result["size"] == [640, 480]
    assert all(b > a for a, b in zip(result["stamps"], result["stamps"][1:]))
    assert result["shape"] == [480, 640, 3]
    assert result["patch_on"] and result["bird"] and result["patch_off"]


def test_unknown_monitor_name_lists_the_available_ones(xvfb_display):
    out = _run_isolated(xvfb_display, """
        from controller.render.window import WindowTarget
        from vpigeon.errors import RenderError
        try:
            WindowTarget("no-such-monitor")
        except RenderError as exc:
            print(exc)
    """)
    assert "monitor 'no-such-monitor' not found; available: 0: " in out


def test_no_display_is_a_clear_render_error():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.run([sys.executable, "-m", "vpigeon.cli", "preview", "--list-monitors"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "error: no X display: DISPLAY is not set" in proc.stderr
    assert "hint: set DISPLAY to the rig's X server" in proc.stderr
    assert "Traceback" not in proc.stderr
