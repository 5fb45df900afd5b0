"""The deployment that displays: install-systemd sets up the rig X server unit and the window
target; the installed units' commands, run as systemd would run them (X server = Xvfb here),
put frames on the X server; a venv the sandbox hides is refused."""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require_program
from controller.session_read import read_frames
from helpers.daemon import wait_frames, wait_socket
from helpers.systemd import INSTALL, REPO, X_SERVER, _install, _unit


def _xunit(prefix: Path) -> Path:
    return prefix / "etc/systemd/system/vpigeon-x.service"


def _lines(unit: Path, key: str) -> list[str]:
    return re.findall(rf"^{key}=(.+)$", unit.read_text(), re.M)


def test_installed_config_and_units_use_the_window_target(tmp_path):
    result = _install(tmp_path, "--monitor", "1", "--x-display", ":3")
    assert result.returncode == 0, result.stderr
    cfg = (tmp_path / "etc/vpigeon/rig.toml").read_text()
    assert re.search(r'^target = "window"', cfg, re.M) and re.search(r'^monitor = "1"', cfg, re.M)
    assert re.search(r"^fifo_priority = 50", cfg, re.M)
    unit = _unit(tmp_path)
    assert "DISPLAY=:3 XAUTHORITY=/run/vpigeon-x/Xauthority" in _lines(unit, "Environment")
    assert _lines(unit, "BindReadOnlyPaths") == ["-/tmp/.X11-unix"]  # the X socket despite PrivateTmp
    assert _lines(unit, "Wants") == ["vpigeon-x.service"] and "vpigeon-x.service" in _lines(unit, "After")
    groups = _lines(unit, "SupplementaryGroups")[0].split()
    assert "video" in groups and "dialout" not in groups  # the sync device is group vpigeon
    render = subprocess.run(["getent", "group", "render"], capture_output=True).returncode == 0
    assert ("render" in groups) == render
    assert "char-drm rw" in _lines(unit, "DeviceAllow")
    assert "drm" not in " ".join(ln for ln in unit.read_text().splitlines() if "render.target" in ln)
    x = _xunit(tmp_path)
    assert _lines(x, "ExecStart")[0].startswith(f"{X_SERVER} :3 -auth /run/vpigeon-x/Xauthority")
    assert _lines(x, "ExecStartPost")[0].endswith("display wait --display :3 --timeout 30")


def test_no_x_server_installs_the_daemon_unit_only(tmp_path):
    result = _install(tmp_path, "--no-x-server")
    assert result.returncode == 0, result.stderr
    assert not _xunit(tmp_path).exists()
    assert _lines(_unit(tmp_path), "Wants") == []


def test_a_venv_the_sandbox_hides_is_refused_with_a_hint(tmp_path):
    venv = tmp_path / "venv"  # under /tmp: PrivateTmp=yes hides it from the service
    (venv / "bin").mkdir(parents=True)
    for name in ("vpigeon", "python"):
        (venv / "bin" / name).symlink_to(REPO / ".venv" / "bin" / name)
    result = subprocess.run(["bash", str(INSTALL), "--prefix", str(tmp_path / "root"), "--venv", str(venv),
                             "--x-server", X_SERVER], capture_output=True, text=True)
    assert result.returncode == 2
    assert f"{venv} is under /home, /root, /run/user or /tmp" in result.stderr
    assert "/opt/vpigeon" in result.stderr and not _unit(tmp_path / "root").exists()


def _free_display() -> int:
    for n in range(90, 400):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return n
    pytest.skip("no free X display number")


def _argv(line: str, drop_group: bool = False) -> list[str]:
    argv = shlex.split(line)
    if drop_group and "--group" in argv:  # group vpigeon exists only after a real install
        i = argv.index("--group")
        del argv[i:i + 2]
    return argv


def test_the_installed_units_commands_put_frames_on_the_x_server(tmp_path, rig_bundle):
    xvfb = require_program("Xvfb", "apt-get install -y xvfb")
    n = _free_display()
    xauth, cfg = tmp_path / "run/Xauthority", tmp_path / "etc/rig.toml"
    result = _install(tmp_path / "root", "--x-server", xvfb, "--x-args", "-screen 0 320x240x24",
                      "--x-display", f":{n}", "--x-auth", str(xauth), "--config", str(cfg))
    assert result.returncode == 0, result.stderr
    staged_cfg = tmp_path / "root" / str(cfg).lstrip("/")
    text = staged_cfg.read_text()  # the installed config, made to run on this test machine:
    for old, new in (("width_px = 1280", "width_px = 320"), ("height_px = 720", "height_px = 240"),
                     ("allow_refresh_mismatch = false", "allow_refresh_mismatch = true"),  # Xvfb
                     ("fifo_priority = 50", "fifo_priority = 0"),
                     ('bundle = ""', f'bundle = "{rig_bundle}"'),  # small: the machine may be busy
                     ('"/var/lib/vpigeon/sessions"', f'"{tmp_path / "sessions"}"'),
                     ('"/run/vpigeon/control.sock"', f'"{tmp_path / "ctl.sock"}"')):
        assert old in text, old
        text = text.replace(old, new, 1)
    cfg.parent.mkdir(parents=True)
    cfg.write_text(text)
    xunit, unit = _xunit(tmp_path / "root"), _unit(tmp_path / "root")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "NOTIFY_SOCKET", "WAYLAND_DISPLAY")}
    env.update(dict(kv.split("=", 1) for kv in shlex.split(_lines(xunit, "Environment")[0])))
    pre = subprocess.run(_argv(_lines(xunit, "ExecStartPre")[0], drop_group=True), env=env,
                         capture_output=True, text=True, timeout=60)
    assert pre.returncode == 0, pre.stderr
    assert oct(xauth.stat().st_mode & 0o777) == "0o640"
    server = subprocess.Popen(_argv(_lines(xunit, "ExecStart")[0]), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    daemon = None
    try:
        post = subprocess.run(_argv(_lines(xunit, "ExecStartPost")[0]), env=env, capture_output=True,
                              text=True, timeout=60)
        assert post.returncode == 0, post.stderr
        denv = {k: v for k, v in env.items() if k != "XAUTHORITY"}
        denv.update(dict(kv.split("=", 1) for kv in shlex.split(_lines(unit, "Environment")[-1])))
        assert denv["DISPLAY"] == f":{n}" and denv["XAUTHORITY"] == str(xauth)
        no_cookie = subprocess.run([sys.executable, "-m", "vpigeon.cli", "display", "list"],
                                   env={**denv, "XAUTHORITY": "/nonexistent"}, capture_output=True,
                                   text=True, timeout=60, cwd=REPO)
        assert no_cookie.returncode == 2 and "Authorization required" in no_cookie.stderr
        daemon = subprocess.Popen(_argv(_lines(unit, "ExecStart")[0]), env=denv, cwd="/",
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        wait_socket(tmp_path / "ctl.sock", daemon)
        wait_frames(tmp_path / "ctl.sock", 60)
        daemon.send_signal(signal.SIGTERM)
        out, _ = daemon.communicate(timeout=30)
        assert daemon.returncode == 0, out.decode()[-2000:]
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
        server.terminate()
        server.wait(timeout=10)
    (session,) = sorted((tmp_path / "sessions").glob("*.sqlite"))
    rows = read_frames(session)
    shown = rows["dropped"] == 0
    assert shown.any() and (rows["presented_ns"][shown] > 0).all()  # (how many: load-dependent)
    assert set(rows["present_source"][shown]) == {1}
