"""Done-when integration: daemon + control socket + sim:// device + headless render + session log.

One daemon run exercises: READY/WATCHDOG/STATUS/STOPPING on a test notify
socket, ctl start / mode / stall / stop, the injected stall detected as the
right dropped frames, watchdog pings stopping during the stall, sync join,
replay bit for bit, and SIGTERM -> exit 0.
"""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from controller.cli_ctl import main as ctl_main
from controller.control import request
from controller.replay import replay
from controller.session_read import read_events, read_frames, read_meta, summarize
from conftest import require_egl
from controller.sdnotify import NotifyListener
from helpers.daemon import start_daemon, stop_daemon, wait_frames, wait_socket, write_config

STALL_MS = 400


@pytest.fixture(scope="module")
def daemon_session(tmp_path_factory, rig_bundle):
    require_egl()
    tmp = tmp_path_factory.mktemp("daemon")
    # the deployed real-time layout (install-systemd writes fifo_priority = 50): on a loaded 2-core
    # machine, SCHED_OTHER rasteriser threads can miss every deadline; where the OS refuses
    # SCHED_FIFO the daemon warns and runs without it
    cfg = write_config(tmp, rig_bundle, extra="[realtime]\nfifo_priority = 50\n")
    from model_export import container
    from model_export.synth import synthesize
    trial = tmp / "trial.npz"
    container.save(trial, synthesize(240, seed=3).data)  # occluded feet: filled in online
    notify = NotifyListener(tmp / "notify.sock")
    proc = start_daemon(cfg, notify=str(tmp / "notify.sock"), watchdog_usec=200_000)
    sock = tmp / "ctl.sock"
    try:
        notify.wait_for("READY=1")
        wait_socket(sock, proc)
        facts = {"socket_mode": stat.S_IMODE(os.stat(sock).st_mode)}
        facts["start"] = request(sock, "start", mode="generate", seed=7)
        st = wait_frames(sock, 120)
        facts["stall_frame"] = stall_frame = st["frame"] + 30
        facts["stall"] = request(sock, "stall", frame=stall_frame, ms=STALL_MS)
        wait_frames(sock, stall_frame + 120)
        facts["hold"] = request(sock, "mode", mode="hold")
        wait_frames(sock, stall_frame + 160)
        facts["regen"] = request(sock, "mode", mode="generate", seed=3)
        wait_frames(sock, stall_frame + 220)
        facts["playback"] = request(sock, "mode", mode="playback", trial=str(trial))
        wait_frames(sock, stall_frame + 300)
        facts["blank"] = request(sock, "mode", mode="blank")
        wait_frames(sock, stall_frame + 320)
        facts["bad"] = request(sock, "mode", mode="fly")
        facts["ctl_rc"] = ctl_main(["ctl", "--socket", str(sock), "status"])
        facts["stop"] = request(sock, "stop")
        facts["after_stop"] = request(sock, "status")
        facts["rc"], facts["output"] = stop_daemon(proc)
        facts["notify"] = notify
        facts["socket_left"] = sock.exists()
        yield facts
    finally:
        if proc.poll() is None:
            proc.kill()
        notify.close()


def test_control_socket_and_commands(daemon_session):
    f = daemon_session
    assert f["socket_mode"] == 0o660
    for key in ("start", "stall", "hold", "regen", "playback", "blank", "stop"):
        assert f[key]["ok"], (key, f[key])
    assert not f["bad"]["ok"] and "fly" in f["bad"]["error"]
    assert f["ctl_rc"] == 0
    assert f["after_stop"]["state"] == "idle"
    assert f["rc"] == 0, f["output"]
    assert not f["socket_left"]


@pytest.mark.timing_sensitive
def test_sd_notify_ready_watchdog_status_stopping(daemon_session):
    n = daemon_session["notify"]
    ready = n.times_of("READY=1")[0]
    pings = np.array(n.times_of("WATCHDOG=1"))
    assert len(pings) > 10 and pings[0] >= ready
    gaps = np.diff(pings)
    # pinged every WATCHDOG_USEC / 2 = 0.1 s, not more often (how close to 0.1 s on a loaded
    # machine is `vpigeon bench timing`)
    assert np.median(gaps) >= 0.1 - 0.02
    # the stalled loop sent nothing for the stall's duration
    assert gaps.max() >= STALL_MS / 1000 * 0.9
    assert any("fps=" in m and "drops=" in m for _, m in n.messages if m.startswith("STATUS="))
    assert n.times_of("STOPPING=1")


def _drop_batches(rows, first):
    """Consecutive dropped rows from ``first`` on, split by their detection time."""
    batches, j = [], first
    while rows["dropped"][j]:
        if batches and rows["started_ns"][j] == rows["started_ns"][batches[-1][0]]:
            batches[-1].append(j)
        else:
            batches.append([j])
        j += 1
    return batches


@pytest.mark.timing_sensitive
def test_injected_stall_is_the_right_dropped_frames(daemon_session):
    from controller.schedule import FrameSchedule
    f = daemon_session
    session = f["stop"]["session"]
    rows, meta = read_frames(session), read_meta(session)
    sched = FrameSchedule(meta["t0_ns"], meta["display_hz"], 0.5)
    (stall,) = [e for e in read_events(session) if e["kind"] == "stall"]
    s = stall["frame_id"]  # the first slot shown from the requested frame on
    assert s >= f["stall_frame"] and rows["dropped"][s] == 0
    assert rows["pulse_ns"][s] - rows["started_ns"][s] >= STALL_MS * 1e6
    batches = _drop_batches(rows, s + 1)
    assert batches, "the stall dropped nothing"
    # the first batch is decided after the stalled frame has finished ...
    detect = int(rows["started_ns"][batches[0][0]])
    assert detect >= rows["pulse_ns"][s]
    # ... and holds exactly the slots missed at that instant (none more, none less)
    assert batches[0] == list(range(s + 1, sched.first_playable(s + 1, detect)))
    missed_at_finish = [j for j in range(s + 1, s + 200) if sched.is_missed(j, int(rows["pulse_ns"][s]))]
    assert len(batches[0]) >= len(missed_at_finish) - 1
    assert len(batches[0]) >= STALL_MS / 1000 * meta["display_hz"] - 2  # at least the stalled slots
    # (how soon the miss is detected -- < 20 ms, a batch within 2 slots of the stall -- depends on
    # the loop getting the CPU back: `vpigeon bench timing`)
    # the slot after the batch is shown (late if the catch-up took long): no cascade of drops
    assert len(batches) == 1 and rows["dropped"][batches[0][-1] + 1] == 0
    d = rows["dropped"] == 1
    assert np.all(rows["presented_ns"][d] == -1) and np.all(rows["device_pulse_us"][d] == -1)


def test_sync_join_and_summary(daemon_session):
    session = daemon_session["stop"]["session"]
    s = summarize(session)
    assert s["frames"] >= s["presented"] > 0.25 * s["frames"]  # lenient: the test machine is shared
    assert s["sync"]["acked"] >= 0.95 * s["presented"]
    assert s["sync"]["photodiode_seen"] >= 0.9 * s["presented"]
    # the sim display has 3 ms latency: photodiode edges joined to their own frames
    assert s["sync"]["present_to_photodiode"]["p50_us"] == pytest.approx(3000, abs=500)
    events = read_events(session)
    modes = [e["detail"]["mode"] for e in events if e["kind"] == "mode"]
    assert modes == ["generate", "hold", "generate", "playback", "blank"]
    assert read_meta(session)["seed"] == 7


def test_replay_matches_bit_for_bit(daemon_session):
    from controller.cli_replay import main as replay_main
    session = daemon_session["stop"]["session"]
    result = replay(session)
    assert result.ok, result
    assert replay_main(["replay", session]) == 0
    rows = read_frames(session)
    assert result.frames == len(rows["frame_id"])
    # and replay is not vacuous: a tampered pose is caught
    import sqlite3
    db = sqlite3.connect(session)
    pose = np.frombuffer(db.execute("SELECT pose FROM frames WHERE frame_id = 50").fetchone()[0], "<f4").copy()
    pose[2] = np.nextafter(pose[2], np.float32(1e9))
    with db:
        db.execute("UPDATE frames SET pose = ? WHERE frame_id = 50", (pose.tobytes(),))
    db.close()
    bad = replay(session)
    assert not bad.ok and bad.first_mismatch == 50 and bad.mismatches == 1
    assert replay_main(["replay", session]) == 1
