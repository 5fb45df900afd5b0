"""The daemon starts and runs without its sync device: every pulse logged ``no_device``, a warning says so."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from conftest import require_egl
from controller import config
from controller.daemon import Daemon
from controller.session_read import read_frames
from firmware_bridge.pulses import PulseStatus
from helpers.daemon import write_config
from vpigeon.errors import DeviceError


def _cfg(tmp_path, rig_bundle, sync: str):
    text = write_config(tmp_path, rig_bundle).read_text()
    text = text.replace('url = "sim://?display_latency_us=3000&seed=1"', sync)
    path = tmp_path / "rig-nodev.toml"
    path.write_text(text)
    return config.load(path)


def test_daemon_runs_without_its_device_and_logs_no_device(tmp_path, rig_bundle, caplog):
    require_egl()
    cfg = _cfg(tmp_path, rig_bundle, 'url = "serial:///dev/vpigeon-no-such-port"\nconnect_timeout_s = 0.2')
    with caplog.at_level(logging.WARNING, logger="controller.parts"):
        assert Daemon(cfg, seconds=0.5, environ={}).run() == 0
    assert any("running without it" in r.getMessage() for r in caplog.records)
    (session,) = (tmp_path / "sessions").glob("*.sqlite")
    f = read_frames(session)
    shown = f["dropped"] == 0
    assert shown.sum() > 0 and np.all(f["pulse_status"][shown] == PulseStatus.NO_DEVICE)


def test_require_device_refuses_to_start_without_it(tmp_path, rig_bundle):
    require_egl()
    cfg = _cfg(tmp_path, rig_bundle, 'url = "serial:///dev/vpigeon-no-such-port"\nconnect_timeout_s = 0.2\n'
                                     'require_device = true')
    with pytest.raises(DeviceError, match="did not connect"):
        Daemon(cfg, seconds=0.5, environ={}).run()
