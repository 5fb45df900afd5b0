"""`vpigeon device list | ping | virtual` (firmware_bridge.cli_device)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require, require_program

from firmware_bridge import cli_device
from firmware_bridge.host import SyncClient
from vpigeon import cli
from vpigeon.errors import DeviceError

from helpers.bridge import FakeBackend, FakeUsbDevice, build_fw_host


def test_device_is_registered_in_the_cli():
    assert cli.COMMANDS["device"][0] == "firmware_bridge.cli_device"


def test_list_json_runs(capsys):
    assert cli.main(["device", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert isinstance(rows, list) and all(r["kind"] in ("serial", "usb") for r in rows)


def test_list_usb_devices_reads_vid_pid_serial():
    rows = cli_device.list_usb_devices(backend=FakeBackend(FakeUsbDevice("S-1", 3)))
    assert rows == [{"kind": "usb", "vid": "16c0", "pid": "05dc", "serial": "S-1", "bus": 1, "address": 3,
                     "url": "usb://16c0:05dc/S-1"}]


def test_ping_json_on_a_sim_device(capsys):
    assert cli.main(["device", "ping", "--url", "sim://?latency_us=300", "--count", "5", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["received"] == 5 and rep["proto_version"] == 1
    assert 600 <= rep["rtt_us"]["min"] <= rep["rtt_us"]["p50"] <= rep["rtt_us"]["max"]
    assert rep["clock_uncertainty_us"] >= 300  # half of the smallest possible round trip (2 x 300 µs)


def test_ping_bad_count_is_an_error(capsys):
    assert cli.main(["device", "ping", "--url", "sim://", "--count", "0"]) == 2
    assert "--count" in capsys.readouterr().err


def _serve_and_ping(argv: list[str]) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "vpigeon.cli", *argv], stdout=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        with SyncClient(path) as client:
            assert len(client.ping(3)) == 3
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_virtual_sim_serves_on_a_pty_until_sigterm():
    _serve_and_ping(["device", "virtual", "--kind", "sim", "--url", "sim://?latency_us=100"])


def test_virtual_host_serves_the_firmware_host_build():
    build_fw_host()
    _serve_and_ping(["device", "virtual", "--kind", "host"])


def test_virtual_simavr_serves_the_avr_elf_in_simavr():
    require_program("avr-gcc", "apt-get install -y gcc-avr avr-libc")
    require("simavr headers", Path("/usr/include/simavr/sim_avr.h").exists(),
            "apt-get install -y simavr libsimavr-dev libelf-dev")
    cli_device.firmware_binary("simavr")
    _serve_and_ping(["device", "virtual", "--kind", "simavr"])


def test_virtual_without_toolchain_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setattr(cli_device, "FIRMWARE_DIR", tmp_path)
    monkeypatch.setattr(cli_device.shutil, "which", lambda name: None)
    with pytest.raises(DeviceError, match="avr-gcc") as err:
        cli_device.firmware_binary("simavr")
    assert "apt-get install" in err.value.hint



def test_info_reports_device_config_heartbeat_and_counters(capsys):
    assert cli.main(["device", "info", "--url", "sim://", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["info"]["proto_version"] == 1 and rep["config_ack"]["pulse_width_us"] == 1000
    assert rep["heartbeat"]["status"] & 1 and rep["counters"]["connects"] == 1
