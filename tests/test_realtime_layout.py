"""The real-time layout: each named thread's scheduling policy, read back from /proc/self/task/*/stat."""

from __future__ import annotations

import os
import threading

import pytest

from conftest import require_egl, require_fifo
from helpers.bridge import wait_for
from controller.realtime import (Role, enter_realtime, leave_realtime, read_proc_stat, role_nice, role_of,
                                 role_priority, thread_table)

LOOP_PRIORITY = 50


def test_roles_and_priorities_are_ordered():
    fifo = [role_priority(r, LOOP_PRIORITY)
            for r in (Role.LOOP, Role.SYNC, Role.LOG, Role.TRACKING, Role.PYTHON, Role.RENDER)]
    assert fifo == sorted(fifo, reverse=True) and len(set(fifo)) == len(fifo) and min(fifo) >= 1
    # the content process: CPU-heavy, far ahead: ordinary scheduling at a high weight
    assert role_priority(Role.CONTENT, LOOP_PRIORITY) == 0 and role_nice(Role.CONTENT, LOOP_PRIORITY) < 0
    assert role_priority(Role.OTHER, LOOP_PRIORITY) == 0 and role_priority(Role.LOOP, 0) == 0
    assert role_nice(Role.CONTENT, 0) == 0  # no layout: nothing changed
    assert role_of("llvmpipe-3") is Role.RENDER and role_of("vpigeon-sync-reader") is Role.SYNC
    assert role_of("vpigeon-session-log") is Role.LOG and role_of("vpigeon-control", python=True) is Role.PYTHON
    assert role_of("python:disk$0") is Role.OTHER  # a native thread we do not know: left alone


def test_layout_of_the_loop_process(tmp_path):
    require_egl()
    require_fifo()
    from controller.records import FrameRing
    from controller.render.headless import HeadlessTarget
    from controller.session_log import SessionLog
    from firmware_bridge.host import SyncClient
    target = HeadlessTarget((64, 48))  # llvmpipe starts its rasteriser threads here
    client = SyncClient("sim://").open(timeout_s=5)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, name="vpigeon-control", daemon=True)
    other.start()
    rt = enter_realtime(LOOP_PRIORITY)
    log = SessionLog(tmp_path / "s.sqlite", FrameRing(64), {}).start()  # started by the FIFO loop thread
    try:
        deadline_rows = None
        for _ in range(200):  # the log thread steps down as its first act
            rows = {r["name"]: r for r in thread_table()}
            if rows["vpigeon-session-log"]["priority"] == role_priority(Role.LOG, LOOP_PRIORITY):
                deadline_rows = rows
                break
            threading.Event().wait(0.01)
        assert deadline_rows is not None, rows
        rows = list(deadline_rows.values())
        by_role = {}
        for r in rows:
            role = Role.LOOP if r["tid"] == threading.get_native_id() else role_of(r["name"], r["python"])
            by_role.setdefault(role, []).append(r)
        assert {Role.LOOP, Role.RENDER, Role.SYNC, Role.LOG, Role.PYTHON} <= set(by_role)
        for role, members in by_role.items():
            for r in members:
                if role is Role.OTHER:
                    assert r["policy"] != os.SCHED_FIFO, r
                elif role_priority(role, LOOP_PRIORITY):
                    assert r["policy"] == os.SCHED_FIFO and r["priority"] == role_priority(role, LOOP_PRIORITY), r
                else:
                    assert r["policy"] == os.SCHED_OTHER and r["nice"] == role_nice(role, LOOP_PRIORITY), r
        assert "vpigeon-control" in [r["name"] for r in by_role[Role.PYTHON]]
        assert all(r["comm"].startswith("llvmpipe") for r in by_role[Role.RENDER])
        assert rt.switch_interval_s == pytest.approx(0.0005)
    finally:
        log.close()
        leave_realtime(rt)
        stop.set()
        client.close()
        target.close()
    assert all(r["policy"] != os.SCHED_FIFO and r["nice"] >= 0 for r in thread_table())  # all undone


def _sched(pid: int) -> tuple[int, int, int]:
    """(policy, rt priority, nice) of process ``pid`` from /proc (fields 41, 40, 19)."""
    _, fields = read_proc_stat(f"/proc/{pid}/stat")
    return int(fields[38]), int(fields[37]), int(fields[16])


def test_content_process_runs_at_its_role(rig_bundle):
    require_fifo()
    from controller import config
    from controller.content_proc import ContentProcess
    content = ContentProcess(config.from_dict({"model": {"bundle": str(rig_bundle)}}), 16, 4,
                             {"priority": LOOP_PRIORITY})
    try:
        policy, _, nice = _sched(content.proc.pid)
        assert policy == os.SCHED_OTHER  # CPU-heavy: ordinary scheduling at a high weight
        assert nice == role_nice(Role.CONTENT, LOOP_PRIORITY) < 0
    finally:
        content.close()


def test_content_process_is_real_time_only_while_in_closed_loop(rig_bundle):
    """A 6 ms lead in closed-loop mode: FIFO just above the rasterisers; back to SCHED_OTHER after."""
    require_fifo()
    from controller import config
    from controller.content_proc import ContentProcess
    closed = (os.SCHED_FIFO, role_priority(Role.CONTENT_CLOSED_LOOP, LOOP_PRIORITY))  # (nice: no effect)
    other = (os.SCHED_OTHER, 0, role_nice(Role.CONTENT, LOOP_PRIORITY))
    assert role_priority(Role.RENDER, LOOP_PRIORITY) < closed[1] < role_priority(Role.PYTHON, LOOP_PRIORITY)
    from controller.parts import open_tracker
    cfg = config.from_dict({"model": {"bundle": str(rig_bundle)},
                            "tracking": {"url": "sim://circle?rate_hz=200", "behaviour": "orient",
                                         "allow_uncalibrated": True}})
    tracker = open_tracker(cfg)
    content = ContentProcess(cfg, 16, 4, {"priority": LOOP_PRIORITY}, tracker_fd=tracker.fd)
    try:
        content.start("closedloop", 1, None)  # waits for the child's reply: the role is applied by then
        assert _sched(content.proc.pid)[:2] == closed
        request = content.set_mode("generate", 1, None)
        assert wait_for(lambda: (content.poll(), any(a[0] == request for a in content.applied))[1], 30.0)
        assert _sched(content.proc.pid) == other
    finally:
        content.close()
        tracker.close()


def test_the_daemon_logs_the_layout_it_applied(tmp_path, rig_bundle):
    require_egl()
    require_fifo()
    from controller import config
    from controller.daemon import Daemon
    from controller.session_read import read_meta
    from helpers.daemon import write_config
    cfg = config.load(write_config(tmp_path, rig_bundle, extra="[realtime]\nfifo_priority = 50\n"))
    assert Daemon(cfg, seconds=0.3, environ={}).run() == 0
    (session,) = (tmp_path / "sessions").glob("*.sqlite")
    rt = read_meta(session)["realtime"]
    assert rt["sched_fifo"] is True
    roles = {r["role"]: r for r in rt["threads"]}
    assert roles["loop"]["priority"] == 50 and roles["sync"]["priority"] == 48
    assert roles["render"]["policy"] == os.SCHED_FIFO and roles["render"]["priority"] == 40
