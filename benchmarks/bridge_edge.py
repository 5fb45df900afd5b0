"""Frame-locked pulses against the C host build's own edge log (part of ``vpigeon bench bridge``).

See :mod:`benchmarks.bridge_pty` for what is measured; this module holds the
``pulse_to_edge`` run and the bare-pty baseline (``pty_one_way``).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus

FRAME_PERIOD_NS = 1_000_000_000 // 120


def _pct_us(values_ns) -> dict:
    """``median_us``, ``p99_us``, ``p99_9_us``, ``max_us`` (and ``n``) of ns values."""
    a = np.asarray(values_ns, dtype=np.float64) / 1e3
    if a.size == 0:
        return {"n": 0}
    q = np.percentile(a, [50, 99, 99.9])
    return {"n": int(a.size), "median_us": float(q[0]), "p99_us": float(q[1]), "p99_9_us": float(q[2]),
            "max_us": float(a.max()), "min_us": float(a.min())}


def _set_fifo(tid: int, priority: int) -> None:
    if priority:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))


def _pulse_thread(client, n: int, priority: int, out: dict) -> None:
    """The rig loop's part: at each 120 Hz deadline a 'present' timestamp, then ``send_pulse`` at once."""
    try:
        _set_fifo(0, priority)
    except OSError as exc:
        out["fifo_error"] = str(exc)
    present, ret, status = [0] * n, [0] * n, [0] * n
    start = time.monotonic_ns() + 50_000_000
    for k in range(n):
        dt = start + k * FRAME_PERIOD_NS - time.monotonic_ns()
        if dt > 0:
            time.sleep(dt / 1e9)
        t0 = time.monotonic_ns()
        status[k] = client.send_pulse(k)
        ret[k] = time.monotonic_ns()
        present[k] = t0
    out.update(present=present, ret=ret, status=status)


def _edge_host_ns(edge_us32: int, near_ns: int) -> int:
    """Host ns of a 32-bit CLOCK_MONOTONIC µs edge time, unwrapped near ``near_ns``."""
    near_us = near_ns // 1000
    d = ((edge_us32 - near_us + (1 << 31)) % (1 << 32)) - (1 << 31)
    return (near_us + d) * 1000


def pulse_to_edge(frames: int, load: int, fifo: int, sync_fifo: int, device_fifo: int,
                  switch_interval_s: float) -> dict:
    """Frame-locked pulses against the C host build's own edge log (module docstring)."""
    from firmware_bridge.cli_device import firmware_binary
    from vpigeon.errors import DeviceError

    try:
        binary = firmware_binary("host")
    except DeviceError as exc:
        return {"pulse_to_edge": {"skipped": str(exc)}}
    burners = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(load)]
    old_switch = sys.getswitchinterval()
    with tempfile.TemporaryDirectory() as tmp:
        edges_path = Path(tmp) / "edges.csv"
        cmd = [str(binary), "--monotonic-clock", "--edges", str(edges_path)]
        if device_fifo:
            cmd = ["chrt", "-f", str(device_fifo), *cmd]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            time.sleep(0.5)  # the burners spin up
            load_before = os.getloadavg()
            client = SyncClient(proc.stdout.readline().strip()).open()
            _set_fifo(client.link.reader_native_id, sync_fifo)
            sys.setswitchinterval(switch_interval_s)
            out: dict = {}
            cpu0 = resource.getrusage(resource.RUSAGE_SELF)
            thread = threading.Thread(target=_pulse_thread, args=(client, frames, fifo, out), name="bench-loop")
            acks, missing = {}, []
            thread.start()
            while thread.is_alive():  # drain like the log writer does
                thread.join(0.5)
                acks.update((a.frame_id, a) for a in client.drain_acks())
                missing += client.drain_missing()
            cpu1 = resource.getrusage(resource.RUSAGE_SELF)
            sys.setswitchinterval(old_switch)
            load_after = os.getloadavg()
            deadline = time.monotonic() + 3
            while client.counters()["pending_acks"] and time.monotonic() < deadline:
                time.sleep(0.01)
            acks.update((a.frame_id, a) for a in client.drain_acks())
            missing += client.drain_missing()
            counters = client.counters()
            client.close()
            pty_alone = pty_one_way(min(frames, 2400), fifo, device_fifo)  # same load, the kernel's share
        finally:
            sys.setswitchinterval(old_switch)
            proc.terminate()
            proc.wait(5)
            for b in burners:
                b.terminate()
                b.wait(5)
        rows = [line.split(",") for line in edges_path.read_text().split()]
    rising = {int(t) for t, level in rows if level == "1"}
    present, ret, status = out["present"], out["ret"], out["status"]
    edge, edge_ack, unmatched = [], [], 0
    for k, a in acks.items():
        if a.device_us % (1 << 32) not in rising:
            unmatched += 1
            continue
        edge.append(_edge_host_ns(a.device_us % (1 << 32), present[k]) - present[k])
        if a.host_ns >= 0:
            edge_ack.append(a.host_ns - present[k])
    sent = sum(1 for st in status if st is PulseStatus.SENT)
    wall_s = (present[-1] - present[0]) / 1e9
    return {
        "pulse_to_edge": {**_pct_us(edge), "source": "host build edge log (CLOCK_MONOTONIC)"},
        "pulse_to_edge_ack": {**_pct_us(edge_ack), "source": "ACK device time mapped by the clock sync"},
        "send_pulse_call": _pct_us([r - p for p, r in zip(present, ret)]),
        "pty_one_way": {**pty_alone, "source": "bare pty, FIFO writer thread -> reader process"},
        "pulse_edge_run": {
            "frames": frames, "sent": sent, "acked": len(acks),
            "missing": {st.name.lower(): sum(1 for p in missing if p.status is st) for st in {p.status for p in missing}},
            "rising_edges": len(rising), "acks_without_edge": unmatched,
            "statuses": {PulseStatus(v).name.lower(): status.count(v) for v in sorted(set(status))},
            "contended": counters["pulses_contended"], "load_burners": load, "fifo": fifo,
            "sync_fifo": sync_fifo, "device_fifo": device_fifo, "switch_interval_s": switch_interval_s,
            "fifo_error": out.get("fifo_error"), "loadavg_before": load_before, "loadavg_after": load_after,
            "wall_s": wall_s, "process_cpu_s": (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime),
            "cpus": os.cpu_count()},
    }


_PTY_READER = """
import os, sys, time
fd, n, prio = map(int, sys.argv[1:4])
if prio:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
out = []
while len(out) < n:
    data = os.read(fd, 4096)
    t = time.monotonic_ns()
    out += [t] * data.count(10)
print(" ".join(map(str, out)))
"""


def pty_one_way(frames: int, fifo: int, reader_fifo: int) -> dict:
    """The kernel's share: 12 bytes written to a pty slave by a FIFO thread at 120 Hz -> a reader process
    (FIFO ``reader_fifo``) on the master wakes with them, µs. No firmware, no SyncClient."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    reader = subprocess.Popen([sys.executable, "-c", _PTY_READER, str(master), str(frames), str(reader_fifo)],
                              pass_fds=(master,), stdout=subprocess.PIPE, text=True)
    sent: list[int] = []

    def write() -> None:
        _set_fifo(0, fifo)
        start = time.monotonic_ns() + 200_000_000
        for k in range(frames):
            dt = start + k * FRAME_PERIOD_NS - time.monotonic_ns()
            if dt > 0:
                time.sleep(dt / 1e9)
            sent.append(time.monotonic_ns())
            os.write(slave, b"0123456789a\n")

    try:
        thread = threading.Thread(target=write, name="bench-pty-writer")
        thread.start()
        thread.join()
        got = [int(t) for t in reader.communicate(timeout=30)[0].split()]
    finally:
        if reader.poll() is None:
            reader.kill()
        os.close(master)
        os.close(slave)
    return _pct_us([g - s for g, s in zip(got, sent)])


def print_edges(res: dict) -> None:
    if "pulse_to_edge" not in res:
        return
    if "skipped" in res["pulse_to_edge"]:
        print(f"pulse_to_edge skipped: {res['pulse_to_edge']['skipped']}")
        return
    run_ = res["pulse_edge_run"]
    print(f"pulse -> edge, fw-host-pty at 120 Hz, {run_['frames']} frames, load {run_['load_burners']} burners, "
          f"loadavg {run_['loadavg_before'][0]:.2f} -> {run_['loadavg_after'][0]:.2f}, statuses {run_['statuses']}")
    for key in ("pulse_to_edge", "pulse_to_edge_ack", "send_pulse_call", "pty_one_way"):
        s = res[key]
        if s.get("n"):
            print(f"  {key:18s} n {s['n']:6d}  median {s['median_us']:8.1f}  p99 {s['p99_us']:8.1f}  "
                  f"p99.9 {s['p99_9_us']:8.1f}  max {s['max_us']:8.1f} us")
