"""The daemon started exactly as the installed unit's ExecStart starts it (issue 8).

systemd runs ExecStart with NOTIFY_SOCKET and WATCHDOG_USEC set. This test
does the same with a test notify socket, checks READY, periodic WATCHDOG,
STATUS and STOPPING, and that the watchdog pings stop while the loop is
stalled on purpose for longer than WATCHDOG_USEC (so systemd would kill and
restart the service).
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
from pathlib import Path

import numpy as np

from controller.control import request
from conftest import require_egl
from controller.sdnotify import NotifyListener
from helpers.daemon import wait_frames, wait_socket, write_config
from helpers.systemd import REPO, _install, _unit

WATCHDOG_USEC = 300_000  # the unit says WatchdogSec=5s; shortened here to keep the test quick
STALL_MS = 1200


def _exec_start(unit: Path) -> list[str]:
    line = re.search(r"^ExecStart=(.+)$", unit.read_text(), re.M).group(1)
    return shlex.split(line)


def test_daemon_under_the_units_exec_start(tmp_path, rig_bundle):
    require_egl()
    cfg = write_config(tmp_path, rig_bundle, autostart=True)
    prefix = tmp_path / "root"
    assert _install(prefix, "--config", str(cfg)).returncode == 0
    argv = _exec_start(_unit(prefix))
    assert argv == [str(REPO / ".venv/bin/vpigeon"), "run", "--config", str(cfg)]
    notify = NotifyListener(tmp_path / "notify.sock")
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_PID")}
    env.update(NOTIFY_SOCKET=str(tmp_path / "notify.sock"), WATCHDOG_USEC=str(WATCHDOG_USEC))
    proc = subprocess.Popen(argv, env=env, cwd="/", stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    sock = tmp_path / "ctl.sock"
    try:
        ready = notify.wait_for("READY=1")
        wait_socket(sock, proc)
        frame = wait_frames(sock, 60)["frame"]
        assert request(sock, "stall", frame=frame + 20, ms=STALL_MS)["ok"]
        wait_frames(sock, frame + 20 + 2 * 120)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out.decode()
    finally:
        if proc.poll() is None:
            proc.kill()
        notify.close()
    pings = np.array(notify.times_of("WATCHDOG=1"))
    assert len(pings) >= 5 and pings[0] >= ready
    gaps = np.diff(pings)
    assert np.median(gaps) <= WATCHDOG_USEC / 1e6  # pinged at least once per watchdog period
    assert gaps.max() >= STALL_MS / 1000 * 0.9 > WATCHDOG_USEC / 1e6  # silent while stalled
    assert any(m.startswith("STATUS=") and "drops=" in m for _, m in notify.messages)
    assert notify.times_of("STOPPING=1")[-1] > pings[-1] - 1e-3
