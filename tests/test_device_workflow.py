"""`vpigeon device`: a missing serial path fails at once; `device virtual` prints the config line."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from controller import config
from controller.config import tomllib
from firmware_bridge import cli_device
from firmware_bridge.host import SyncClient
from vpigeon.cli import main as cli_main
from vpigeon.errors import DeviceError


@pytest.mark.parametrize("url", ["serial:///dev/nonexistent", "/dev/nonexistent?baudrate=500000",
                                 "serial:///dev/nonexistent?baudrate=500000"])
def test_missing_serial_path_fails_before_connecting(url, monkeypatch, capsys):
    monkeypatch.setattr("firmware_bridge.host.SyncClient.__init__",
                        lambda *a, **k: pytest.fail("tried to connect"))
    assert cli_main(["device", "ping", "--url", url]) == 2
    err = capsys.readouterr().err
    assert "error: sync device" in err and "/dev/nonexistent does not exist" in err
    assert "hint: `vpigeon device list`" in err


@pytest.mark.parametrize("url", ["sim://", "serial://?serial_number=ABC", "loop://", "usb://16c0:05dc"])
def test_other_urls_are_not_checked_for_a_path(url):
    cli_device.check_local_port(url)  # no error: nothing local to check


def test_check_names_the_path():
    with pytest.raises(DeviceError, match="/dev/ttyNOPE does not exist"):
        cli_device.check_local_port("serial:///dev/ttyNOPE")


def test_virtual_prints_the_pty_and_the_sync_url_line_for_the_config():
    proc = subprocess.Popen([sys.executable, "-m", "vpigeon.cli", "device", "virtual"],
                            stdout=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        line = proc.stdout.readline().strip()
        assert path.startswith("/dev/") and line.startswith(f'sync.url = "serial://{path}"')
        table = tomllib.loads(line)  # pasted into rig.toml it is valid TOML and a valid config
        cfg = config.from_dict(table)
        assert cfg.sync.url == f"serial://{path}"
        with SyncClient(cfg.sync.url) as client:
            assert len(client.ping(2)) == 2
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
