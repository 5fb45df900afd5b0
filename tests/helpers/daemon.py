"""Shared parts of the daemon integration tests: a config, a notify socket, a daemon process.

The small bundle they run is the ``rig_bundle`` fixture in ``tests/conftest.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from controller.control import request

ROOT = Path(__file__).resolve().parents[2]


def write_config(tmp_path: Path, bundle: Path, autostart: bool = False, extra: str = "") -> Path:
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f"""
[display]
width_px = 96
height_px = 64
[render]
samples = 0
photodiode_size_px = 8
[model]
bundle = "{bundle}"
[sync]
url = "sim://?display_latency_us=3000&seed=1"
display_latency_ms = 3.0
[session]
log_dir = "{tmp_path / 'sessions'}"
autostart = {str(autostart).lower()}
seed = 5
[control]
socket = "{tmp_path / 'ctl.sock'}"
{extra}
""")
    return cfg


def start_daemon(cfg: Path, notify: str | None = None, seconds: float | None = None,
                 watchdog_usec: int | None = None) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
    if notify:
        env["NOTIFY_SOCKET"] = notify
    if watchdog_usec:
        env["WATCHDOG_USEC"] = str(watchdog_usec)
    cmd = [sys.executable, "-m", "vpigeon.cli", "run", "--config", str(cfg)]
    if seconds:
        cmd += ["--seconds", str(seconds)]
    return subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def wait_socket(path: Path, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise AssertionError(f"daemon exited {proc.returncode}: {proc.stdout.read().decode()}")
        if path.exists():
            try:
                if request(path, "status", timeout_s=5).get("ok"):
                    return
            except Exception:
                pass
        time.sleep(0.05)
    raise AssertionError("control socket did not come up")


def wait_frames(sock: Path, n: int, timeout_s: float = 30.0) -> dict:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        st = request(sock, "status")
        if st.get("frame", -1) >= n:
            return st
        time.sleep(0.02)
    raise AssertionError(f"daemon did not reach frame {n}: {st}")


def stop_daemon(proc: subprocess.Popen, sig=signal.SIGTERM, timeout_s: float = 30.0) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    out, _ = proc.communicate(timeout=timeout_s)
    return proc.returncode, out.decode()
