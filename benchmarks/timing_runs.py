"""The two heavier runs behind ``vpigeon bench timing``: PINGs to the AVR in simavr, a stalled daemon."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import serial

from benchmarks.bridge_simavr import FW_DIR
from controller.sdnotify import NotifyListener
from firmware_bridge import messages as m
from firmware_bridge.clocksync import PingSample
from firmware_bridge.codec import FrameDecoder


def simavr_ping_samples(n: int, gap_s: float = 0.03) -> list[PingSample] | None:
    """``n`` PING/PONG exchanges with ``vpigeon-simavr`` (None when it is not built)."""
    binary = FW_DIR / "build" / "vpigeon-simavr"
    if not binary.exists():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen([str(binary), "--edges", str(Path(tmp) / "edges.csv")],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            with serial.Serial(proc.stdout.readline().strip(), baudrate=500000, timeout=0.01) as port:
                return _pings(port, n, gap_s)
        finally:
            proc.terminate()
            proc.wait(10)


def _pings(port: serial.Serial, n: int, gap_s: float) -> list[PingSample]:
    dec, seq = FrameDecoder(synced=False), 0

    def exchange(message, want, timeout_s=10.0):
        nonlocal seq
        h0 = time.monotonic_ns()
        port.write(b"\0" + m.encode(message, seq))
        seq = (seq + 1) & 0xFF
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            data = port.read(max(1, port.in_waiting))
            h3 = time.monotonic_ns()
            for payload in dec.feed(data):
                msg = m.decode_payload(payload).message
                if isinstance(msg, want):
                    return h0, msg, h3
        return None

    for _ in range(50):
        if exchange(m.Hello(), m.Info, 0.2):
            break
    exchange(m.Config(heartbeat_ms=0, host_timeout_ms=0), m.ConfigAck)
    samples = []
    for token in range(n):
        got = exchange(m.Ping(token), m.Pong)
        if got is not None:
            h0, pong, h3 = got
            samples.append(PingSample(h0, pong.t_rx_us, pong.t_tx_us, h3))
        time.sleep(gap_s)
    return samples


def daemon_stall_run(stall_ms: int, watchdog_usec: int) -> dict:
    """Run `vpigeon run` (default bundle, headless 96x64, sim://), stall it, read the log and sd_notify."""
    from controller.control import request
    from controller.render.headless import egl_available
    from controller.session_read import read_events, read_frames, read_meta
    from controller.schedule import FrameSchedule
    if not egl_available():
        return {"skipped": "no headless EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)"}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cfg = tmp / "rig.toml"
        cfg.write_text(f'[display]\nwidth_px = 96\nheight_px = 64\n[session]\nlog_dir = "{tmp}"\nautostart = true\n'
                       f'[control]\nsocket = "{tmp}/c.sock"\n')
        notify = NotifyListener(tmp / "notify.sock")
        env = {**os.environ, "NOTIFY_SOCKET": str(tmp / "notify.sock"), "WATCHDOG_USEC": str(watchdog_usec)}
        proc = subprocess.Popen([sys.executable, "-m", "vpigeon.cli", "run", "--config", str(cfg)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            frame = _wait_frame(request, tmp / "c.sock", 120)
            request(tmp / "c.sock", "stall", frame=frame + 30, ms=stall_ms)
            _wait_frame(request, tmp / "c.sock", frame + 30 + 2 * stall_ms * 120 // 1000)
            session = request(tmp / "c.sock", "stop")["session"]
            request(tmp / "c.sock", "shutdown")
            proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
            notify.close()
        rows, meta = read_frames(session), read_meta(session)
        (stall,) = [e for e in read_events(session) if e["kind"] == "stall"]
        s = stall["frame_id"]
        j = s + 1
        while rows["dropped"][j] and rows["started_ns"][j] == rows["started_ns"][s + 1]:
            j += 1
        sched = FrameSchedule(meta["t0_ns"], meta["display_hz"], 0.5)
        pings = notify.times_of("WATCHDOG=1")
        gaps = sorted(b - a for a, b in zip(pings, pings[1:]))
    return {"detect_ms": (rows["started_ns"][s + 1] - rows["pulse_ns"][s]) / 1e6, "batch": j - s - 1,
            "stall_slots": stall_ms * meta["display_hz"] / 1000, "period_s": sched.period_ns / 1e9,
            "watchdog_median_s": gaps[len(gaps) // 2] if gaps else float("nan")}


def _wait_frame(request, sock: Path, n: int, timeout_s: float = 120.0) -> int:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            st = request(sock, "status")
            if st.get("frame", -1) >= n:
                return st["frame"]
        except Exception:  # the socket is not up yet
            pass
        time.sleep(0.05)
    raise TimeoutError(f"the daemon did not reach frame {n} in {timeout_s:g} s")
