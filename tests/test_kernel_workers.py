"""realtime.kernel_workers_priority: the kernel's kworker threads raised while the rig runs, then restored."""

from __future__ import annotations

import logging
import os

import pytest

from conftest import require
from controller import config
from controller.kernel_workers import KernelWorkerBoost, kernel_worker_pids
from controller.realtime import enter_realtime, leave_realtime
from vpigeon.errors import ConfigError


def _stat(proc, pid: int, comm: str, ppid: int) -> None:
    (proc / str(pid)).mkdir()
    (proc / str(pid) / "stat").write_text(f"{pid} ({comm}) S {ppid} {pid} {pid} 0 -1 4194368 0 0\n")


def test_only_kthreadd_children_named_kworker_are_kernel_workers(tmp_path):
    _stat(tmp_path, 1, "systemd", 0)
    _stat(tmp_path, 2, "kthreadd", 0)
    _stat(tmp_path, 55, "kworker/0:1-events", 2)
    _stat(tmp_path, 56, "kworker/u4:2 (flush)", 2)  # a comm with a space and parentheses
    _stat(tmp_path, 77, "kworker", 1)  # a user process that calls itself kworker
    _stat(tmp_path, 99, "ksoftirqd/0", 2)
    (tmp_path / "self").mkdir()
    assert kernel_worker_pids(str(tmp_path)) == [55, 56]


def test_a_refusal_is_said_once_and_changes_nothing(monkeypatch, caplog):
    import controller.kernel_workers as kw
    monkeypatch.setattr(kw, "kernel_worker_pids", lambda proc="/proc": [101, 102])
    monkeypatch.setattr(kw.os, "sched_getscheduler", lambda pid: os.SCHED_OTHER)

    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(kw.os, "sched_setscheduler", refuse)
    boost = KernelWorkerBoost(45)
    with caplog.at_level(logging.WARNING, logger="controller.kernel_workers"):
        assert boost.apply() == 0 and boost.apply() == 0
    assert boost.refused and not boost.changed
    assert len(caplog.records) == 1 and "CAP_SYS_NICE" in caplog.records[0].getMessage()
    assert boost.as_dict() == {"priority": 45, "raised": 0, "refused": boost.refused}


def test_off_by_default_and_validated():
    assert config.from_dict({}).realtime.kernel_workers_priority == 0
    assert KernelWorkerBoost(0).start().apply() == 0
    with pytest.raises(ConfigError, match="realtime.kernel_workers_priority"):
        config.from_dict({"realtime": {"kernel_workers_priority": 120}})


def _may_set(pid: int) -> bool:
    """Whether this process may set ``pid``'s scheduling (probed by setting the policy it has)."""
    try:
        os.sched_setscheduler(pid, os.sched_getscheduler(pid), os.sched_getparam(pid))
        return True
    except OSError:
        return False


def test_enter_realtime_raises_the_workers_and_leave_restores_them():
    workers = kernel_worker_pids()
    require("kworker threads visible in /proc (not in a PID namespace)", bool(workers),
            "run on the host or in a VM, not in a container with its own PID namespace")
    require("permission to set other processes' scheduling (CAP_SYS_NICE)", _may_set(workers[0]),
            "run as root, or grant CAP_SYS_NICE")
    before = {pid: os.sched_getscheduler(pid) for pid in workers}
    report = enter_realtime(0, freeze_gc=False, switch_interval_us=0, kernel_workers_priority=1)
    try:
        raised = sorted(report.boost.changed)
        assert raised and report.as_dict()["kernel_workers"]["raised"] == len(raised)
        alive = set(kernel_worker_pids())
        assert all(os.sched_getscheduler(p) == os.SCHED_FIFO for p in raised if p in alive)
    finally:
        leave_realtime(report)
    assert report.as_dict()["kernel_workers"] == {"priority": 1, "raised": len(raised), "refused": None}
    alive = set(kernel_worker_pids())
    assert all(os.sched_getscheduler(p) == before[p] for p in raised if p in alive)
