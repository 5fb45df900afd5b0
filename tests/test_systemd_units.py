"""systemd/: unit file, udev rules and the install script (issue 8)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from conftest import require_program
from helpers.systemd import INSTALL, MAX_EXPOSURE, REPO, X_SERVER, _install, _unit  # noqa: F401

@pytest.fixture
def staged(tmp_path: Path) -> Path:
    result = _install(tmp_path, "--vid", "2341", "--pid", "0043", "--serial", "VP0001")
    assert result.returncode == 0, result.stderr
    return tmp_path


def test_install_fills_every_placeholder(staged):
    for path in (_unit(staged), staged / "etc/udev/rules.d/99-vpigeon.rules",
                 staged / "etc/systemd/system/vpigeon-x.service"):
        text = path.read_text()
        assert not re.search(r"@[A-Z_]+@", text), f"unfilled placeholder in {path}"
    unit = _unit(staged).read_text()
    assert f"ExecStart={REPO / '.venv'}/bin/vpigeon run --config /etc/vpigeon/rig.toml" in unit
    assert (staged / "etc/vpigeon/rig.toml").is_file()


def test_install_is_idempotent_and_keeps_config(staged):
    before = {p: p.read_bytes() for p in staged.rglob("*") if p.is_file()}
    config = staged / "etc/vpigeon/rig.toml"
    config.write_text(config.read_text() + "\n# edited by the lab\n")
    before[config] = config.read_bytes()
    assert _install(staged, "--vid", "2341", "--pid", "0043", "--serial", "VP0001").returncode == 0
    after = {p: p.read_bytes() for p in staged.rglob("*") if p.is_file()}
    assert after == before


def test_uninstall_removes_unit_and_rules(staged):
    result = subprocess.run(["bash", str(INSTALL), "--uninstall", "--prefix", str(staged)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert not _unit(staged).exists()
    assert not (staged / "etc/systemd/system/vpigeon-x.service").exists()
    assert not (staged / "etc/udev/rules.d/99-vpigeon.rules").exists()
    assert (staged / "etc/vpigeon/rig.toml").exists(), "uninstall without --purge keeps the config"


@pytest.mark.parametrize("args, needle", [
    (["--vid", "xyz"], "--vid must be 4 hex digits"),
    (["--serial", "a b"], "--serial may hold"),
    (["--bogus"], "unknown option"),
    (["--sync-driver", "cp210x"], "--sync-driver must be acm, ftdi or usb"),
])
def test_install_rejects_bad_arguments(tmp_path, args, needle):
    result = _install(tmp_path, *args)
    assert result.returncode == 2
    assert needle in result.stderr


def test_udev_rules_are_well_formed(staged):
    rules = (staged / "etc/udev/rules.d/99-vpigeon.rules").read_text()
    token = re.compile(r'^\s*[A-Z_]+(\{[^}]+\})?\s*(==|!=|\+=|=|:=)\s*"[^"]*"\s*$')
    lines = [ln for ln in rules.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert lines
    for line in lines:
        for part in line.split(","):
            assert token.match(part), f"malformed udev token {part!r} in {line!r}"
    assert 'SYMLINK+="vpigeon-sync"' in rules
    assert 'ATTRS{serial}=="VP0001"' in rules
    assert 'ATTR{latency_timer}="1"' in rules
    device_lines = [ln for ln in lines if "idVendor" in ln]
    assert len(device_lines) == 2 and all('GROUP="vpigeon"' in ln for ln in device_lines)
    assert 'ATTR{serial}=="VP0001"' in device_lines[1]  # the raw USB node too, keyed on the serial


def _unit_values(unit: Path, key: str) -> list[str]:
    return re.findall(rf"^{key}=(.*)$", unit.read_text(), re.M)


@pytest.mark.parametrize("driver, device_class", [
    (None, "char-ttyACM"), ("acm", "char-ttyACM"), ("ftdi", "char-ttyUSB"), ("usb", "char-usb_device"),
])
def test_device_access_is_the_sync_device_and_its_class_only(tmp_path, driver, device_class):
    extra = ["--sync-driver", driver] if driver else []
    assert _install(tmp_path, *extra).returncode == 0
    allowed = _unit_values(_unit(tmp_path), "DeviceAllow")
    assert sorted(allowed) == sorted(["/dev/vpigeon-sync rw", f"{device_class} rw", "char-drm rw"])
    assert _unit_values(_unit(tmp_path), "DevicePolicy") == ["closed"]


def test_unit_caps_tasks_and_memory(staged):
    unit = _unit(staged)
    tasks, = _unit_values(unit, "TasksMax")
    memory, = _unit_values(unit, "MemoryMax")
    assert 32 <= int(tasks) <= 1024  # the daemon runs ~18 threads on 2 cores, llvmpipe one per core more
    assert re.fullmatch(r"\d+[MG]", memory)
    assert _unit_values(unit, "Restart") == ["on-failure"]  # an oom-kill restarts the rig


def test_systemd_analyze_verify(staged):
    analyze = require_program("systemd-analyze", "apt-get install systemd")
    for unit in (_unit(staged), staged / "etc/systemd/system/vpigeon-x.service"):
        result = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True)
        assert result.returncode == 0, result.stdout + result.stderr


def test_security_exposure_within_target(staged):
    analyze = require_program("systemd-analyze", "apt-get install systemd")
    result = subprocess.run([analyze, "security", "--offline=yes", str(_unit(staged))],
                            capture_output=True, text=True)
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", result.stdout + result.stderr)
    assert match, result.stdout + result.stderr
    assert float(match.group(1)) <= MAX_EXPOSURE


def test_cli_front_end_runs_the_install_script(tmp_path):
    from vpigeon import cli

    code = cli.main(["install-systemd", "--prefix", str(tmp_path), "--venv", str(REPO / ".venv"),
                     "--x-server", X_SERVER, "--allow-hidden-paths"])
    assert code == 0
    assert _unit(tmp_path).is_file()
    assert cli.main(["install-systemd", "--uninstall", "--prefix", str(tmp_path)]) == 0
    assert not _unit(tmp_path).exists()
