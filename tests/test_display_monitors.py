"""Monitors across X screens and RandR outputs, `vpigeon display list`, and selection proved on a
two-screen Xvfb: the window opens on the chosen screen, checked by the X server's geometry."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import run_xvfb
from controller.render.monitors import (EdidInfo, MonitorInfo, format_table, mode_refresh_hz,
                                        parse_edid, select_monitor, split_display)
from helpers.display import ROOT, WINDOW_FACTS, display_env, run_isolated
from vpigeon.errors import RenderError

SCREENS = ("320x240x24", "200x160x24")  # two X screens of different sizes: the geometry tells them apart


@pytest.fixture(scope="module")
def two_screens():
    with run_xvfb(*SCREENS) as display:
        yield display


def _edid(name: bytes = b"DELL U2415", serial: bytes = b"7MT0184") -> bytes:
    blob = bytearray(128)
    blob[:8] = bytes([0, 255, 255, 255, 255, 255, 255, 0])
    blob[8:10] = (((4 << 10) | (5 << 5) | 12)).to_bytes(2, "big")  # "DEL"
    blob[10:12] = (0xA0C5).to_bytes(2, "little")
    blob[12:16] = (12345678).to_bytes(4, "little")
    blob[17] = 30  # 2020
    for start, tag, text in ((54, 0xFC, name), (72, 0xFF, serial)):
        blob[start + 3], blob[start + 5:start + 18] = tag, (text + b"\n").ljust(13, b" ")
    return bytes(blob)


def test_parse_edid_reads_maker_product_serial_and_name():
    info = parse_edid(_edid())
    assert info == EdidInfo("DEL", 0xA0C5, 12345678, "DELL U2415", "7MT0184", 2020)
    assert parse_edid(b"\x00" * 128) is None and parse_edid(_edid()[:100]) is None


def test_mode_refresh_is_exact_not_an_integer():
    assert mode_refresh_hz(148_500_000, 2200, 1125) == pytest.approx(60.0)
    assert mode_refresh_hz(148_351_648, 2200, 1125) == pytest.approx(59.94, abs=1e-3)  # 60000/1001
    assert mode_refresh_hz(74_250_000, 2200, 1125, flags=0x10) == pytest.approx(60.0)  # interlaced
    assert mode_refresh_hz(0, 0, 0) == 0.0  # Xvfb: no timings


def test_split_display_names_the_x_screen():
    assert split_display(":0") == (":0", 0)
    assert split_display("host:3.1") == ("host:3", 1)
    with pytest.raises(RenderError, match="not an X display name"):
        split_display("wayland-0")


#: two X screens, two RandR outputs on screen 0 (a RandR layout), repeated output names across screens
LAYOUT = [MonitorInfo(0, "DP-1", (1920, 1080), 144.0, (530, 300), (0, 0), 0, ":0.0", True, 66,
                      EdidInfo("DEL", 1, 2, "DELL P2419H", "")),
          MonitorInfo(1, "HDMI-1", (1920, 1080), 119.88, (520, 290), (1920, 0), 0, ":0.0", False, 67,
                      EdidInfo("VPX", 3, 4, "VIEWPixx", "VPX-0042")),
          MonitorInfo(2, "HDMI-1", (1280, 1024), 60.0, (340, 270), (0, 0), 1, ":0.1", True, 70)]


def test_select_by_index_name_qualified_name_and_edid_name():
    assert select_monitor(LAYOUT, 1).index == 1 and select_monitor(LAYOUT, "2").index == 2
    assert select_monitor(LAYOUT, "DP-1").index == 0
    assert select_monitor(LAYOUT, ":0.1/HDMI-1").index == 2
    assert select_monitor(LAYOUT, "VIEWPixx").index == 1 and select_monitor(LAYOUT, "viewpix").index == 1


@pytest.mark.parametrize("choice, words", [(7, "index 7 not found"), ("LG", "'LG' not found"),
                                           ("HDMI-1", "'HDMI-1' is ambiguous")])
def test_a_bad_choice_lists_every_monitor(choice, words):
    with pytest.raises(RenderError, match=words) as info:
        select_monitor(LAYOUT, choice)
    text = str(info.value)
    assert "0: ':0.0/DP-1' 1920x1080 @ 144 Hz (DELL P2419H)" in text
    assert "2: ':0.1/HDMI-1' 1280x1024 @ 60 Hz" in text
    assert "vpigeon display list" in info.value.hint


def test_format_table_shows_position_size_mm_refresh_and_identity():
    lines = format_table(LAYOUT)
    assert len(lines) == 4 and "refresh Hz" in lines[0]
    assert "119.880" in lines[2] and "EDID VPX VIEWPixx VPX-0042" in lines[2]
    assert lines[1].startswith(" 0*") and "1920+0" in lines[2] and "no EDID" in lines[3]


def test_list_monitors_walks_both_x_screens(two_screens):
    out = run_isolated(two_screens, """
        import json
        from controller.render.monitors import list_monitors
        print(json.dumps([m.as_dict() for m in list_monitors()]))
    """)
    assert [(m["index"], m["screen"], m["size_px"]) for m in out] == [(0, 0, [320, 240]), (1, 1, [200, 160])]
    assert [m["display"] for m in out] == [f"{two_screens}.0", f"{two_screens}.1"]
    assert all(m["physical_size_mm"][0] > 0 and m["name"] for m in out)


def test_display_list_cli_table_and_json(two_screens):
    cmd = [sys.executable, "-m", "vpigeon.cli", "display", "list"]
    table = subprocess.run(cmd, env=display_env(two_screens), capture_output=True, text=True, cwd=ROOT,
                           timeout=60)
    assert table.returncode == 0, table.stderr
    assert f"{two_screens}.1/screen" in table.stdout and "200x160" in table.stdout
    as_json = subprocess.run(cmd + ["--json"], env=display_env(two_screens), capture_output=True,
                             text=True, cwd=ROOT, timeout=60)
    assert [m["size_px"] for m in json.loads(as_json.stdout)] == [[320, 240], [200, 160]]


def test_display_list_without_a_display_says_what_to_set():
    env = display_env("")
    env.pop("DISPLAY")
    proc = subprocess.run([sys.executable, "-m", "vpigeon.cli", "display", "list"], env=env,
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "error: no X display: DISPLAY is not set" in proc.stderr and "hint: set DISPLAY" in proc.stderr


OPEN_ON = WINDOW_FACTS + """
    import json, sys
    from controller.render.scene import RenderSettings
    from controller.render.window import WindowTarget
    choice, fullscreen, size = sys.argv[1], sys.argv[2] == "1", tuple(map(int, sys.argv[3].split("x")))
    target = WindowTarget(choice, RenderSettings(photodiode_size_px=8), fullscreen=fullscreen, size_px=size)
    target.draw_blank(True)
    target.present()
    print(json.dumps(window_facts(target)))
    target.close()
"""


def _open_on(display: str, choice: str, fullscreen: bool, size: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", __import__("textwrap").dedent(OPEN_ON), choice,
                           "1" if fullscreen else "0", size], env=display_env(display),
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("choice", ["1", ":{display}.1/screen"])
def test_fullscreen_opens_on_the_second_x_screen(two_screens, choice):
    facts = _open_on(two_screens, choice.format(display=two_screens[1:]), True, "200x160")
    assert facts["screen"] == 1 and facts["monitor"] == 1
    assert facts["window_px"] == [200, 160] == facts["framebuffer_px"] and facts["root_xy"] == [0, 0]
    assert facts["fullscreen"] and facts["cursor_hidden"] and facts["display_env"] == f"{two_screens}.1"


def test_fullscreen_on_the_first_screen(two_screens):
    facts = _open_on(two_screens, "0", True, "320x240")
    assert facts["screen"] == 0 and facts["window_px"] == [320, 240] and facts["fullscreen"]


def test_desktop_window_has_the_configured_size_on_the_chosen_screen(two_screens):
    facts = _open_on(two_screens, "1", False, "120x90")
    assert facts["screen"] == 1 and facts["window_px"] == [120, 90] == facts["framebuffer_px"]
    assert facts["root_xy"] == [40, 40]  # the monitor's corner + the window offset (no window manager)
    assert not facts["fullscreen"] and not facts["cursor_hidden"]


def test_fullscreen_size_mismatch_is_refused_naming_both_or_warned(two_screens):
    code = """
        import json
        from controller.render.window import WindowTarget
        from vpigeon.errors import RenderError
        try:
            WindowTarget("0", size_px=(1280, 720))
            refused = None
        except RenderError as exc:
            refused = [str(exc), exc.hint]
        target = WindowTarget("0", size_px=(1280, 720), mode_mismatch="warn")
        print(json.dumps({"refused": refused, "warned_size": list(target.size_px)}))
    """
    out = run_isolated(two_screens, code)
    message, hint = out["refused"]
    assert "320x240" in message and "1280x720" in message and "display.mode_mismatch" in hint
    assert out["warned_size"] == [320, 240]
