"""sd_notify client (path and abstract sockets, loop-driven watchdog) and realtime fallbacks."""

import os
import uuid

from controller import realtime
from controller.sdnotify import SdNotifier
from controller.sdnotify import NotifyListener


def _drain(listener, n, timeout_s=5.0):
    import time
    end = time.monotonic() + timeout_s
    while len(listener.messages) < n and time.monotonic() < end:
        time.sleep(0.01)
    return [m for _, m in listener.messages]


def test_path_socket_ready_status_stopping(tmp_path):
    listener = NotifyListener(tmp_path / "n.sock")
    try:
        n = SdNotifier({"NOTIFY_SOCKET": str(tmp_path / "n.sock")})
        assert n.enabled
        n.ready("up")
        n.status("fps=120.0 drops=0")
        n.stopping()
        assert _drain(listener, 3) == ["READY=1\nSTATUS=up", "STATUS=fps=120.0 drops=0", "STOPPING=1"]
    finally:
        listener.close()


def test_abstract_socket():
    name = f"@vpigeon-test-{uuid.uuid4().hex}"
    listener = NotifyListener(name)
    try:
        n = SdNotifier({"NOTIFY_SOCKET": name})
        n.ready()
        assert _drain(listener, 1) == ["READY=1"]
    finally:
        listener.close()


def test_watchdog_pings_only_when_the_loop_advances_by_half_the_period(tmp_path):
    listener = NotifyListener(tmp_path / "n.sock")
    try:
        n = SdNotifier({"NOTIFY_SOCKET": str(tmp_path / "n.sock"), "WATCHDOG_USEC": "1000000"})
        assert n.watchdog_interval_ns == 500_000_000
        for t_ms in range(0, 2001, 10):  # the loop ticking every 10 ms for 2 s
            n.watchdog(t_ms * 1_000_000)
        assert _drain(listener, 5) == ["WATCHDOG=1"] * 5  # at 0, 0.5, 1.0, 1.5, 2.0 s
    finally:
        listener.close()


def test_watchdog_for_another_pid_and_no_socket_are_silent():
    n = SdNotifier({"NOTIFY_SOCKET": "/nonexistent/x", "WATCHDOG_USEC": "100", "WATCHDOG_PID": "1"})
    assert n.watchdog_interval_ns == 0
    assert not SdNotifier({}).enabled and not SdNotifier({}).ready()
    gone = SdNotifier({"NOTIFY_SOCKET": "/nonexistent/x"})
    assert not gone.ready() and gone.failed == 1  # never raises


def test_realtime_applies_or_falls_back_with_a_report():
    before = os.sched_getaffinity(0)
    rep = realtime.enter_realtime(fifo_priority=10, cpu=0, lock_memory=True, freeze_gc=True)
    try:
        import gc
        assert rep.gc_frozen and not gc.isenabled()
        for field in ("sched_fifo", "affinity", "mlockall"):
            value = getattr(rep, field)
            assert value is True or (isinstance(value, str) and value.startswith("refused"))
        if rep.affinity is True:
            assert os.sched_getaffinity(0) == {0}
    finally:
        realtime.leave_realtime(rep)
    import gc
    assert gc.isenabled() and os.sched_getaffinity(0) == before
