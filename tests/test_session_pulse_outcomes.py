"""Every frame's pulse is accounted in its own row: ACKED, or why not (immediate or later outcome)."""

from __future__ import annotations

import dataclasses

import numpy as np

from conftest import require_egl
from controller import config
from controller.daemon import Daemon
from controller.session_read import read_frames, read_meta, summarize
from firmware_bridge.pulses import IMMEDIATE, LATER, PulseStatus
from helpers.daemon import write_config


def test_lossy_link_every_pulse_has_a_final_status_in_its_row(tmp_path, rig_bundle):
    require_egl()
    extra = "[realtime]\nfifo_priority = 50\n"
    cfg = config.load(write_config(tmp_path, rig_bundle, extra=extra))
    cfg = dataclasses.replace(cfg, sync=dataclasses.replace(cfg.sync, url="sim://?drop=0.004&seed=11"))  # lossy
    assert Daemon(cfg, seconds=3.0, environ={}).run() == 0
    (session,) = (tmp_path / "sessions").glob("*.sqlite")
    f = read_frames(session)
    shown = f["dropped"] == 0
    status = f["pulse_status"]
    assert np.all(status[~shown] == PulseStatus.NONE)  # nothing asked for a dropped slot
    final = {int(PulseStatus.ACKED)} | {int(s) for s in IMMEDIATE | LATER} - {int(PulseStatus.SENT)}
    assert set(status[shown].tolist()) <= final, set(status[shown].tolist())  # none left "sent"
    acked = status == PulseStatus.ACKED
    assert np.array_equal(acked, f["device_pulse_us"] >= 0)  # ACKED exactly where the ACK joined
    lost = shown & ~acked
    assert lost.any(), "the lossy link lost nothing: raise drop="
    meta = read_meta(session)
    counters = meta["device_counters"]
    assert counters["acked"] == int(acked.sum())
    assert counters["overflow_events"] == 0  # the log drains the device's own messages
    device = meta["device_messages"]
    assert device["counts"]["heartbeat"] >= 1 and device["latest_heartbeat"]["status"] & 0x01  # configured
    s = summarize(session)
    assert s["sync"]["pulse_status"].get("acked") == int(acked.sum())
    assert sum(s["sync"]["pulse_status"].values()) == int(shown.sum())
    fired = int((status[shown] == PulseStatus.FIRED).sum())  # ACK lost, a later ACK_MASK said its edge happened
    assert s["sync"]["on_the_wire"] == int(acked.sum()) + fired
