"""Sync-device faults against the C host build: a hang (SIGSTOP) and a reboot (SIGUSR1) while pulsing.

``vpigeon-fw-host --monotonic-clock --edges FILE`` on a pty; a thread pulses
at 120 Hz like the rig loop (present timestamp, then ``send_pulse``). The
device is stopped for ``--hang-s`` seconds, later reset. Reported: when the
client noticed each fault (its link events) relative to the fault, every
frame's outcome, and the device's own edge log against the pulses logged:
pulses on the wire must equal ACKed pulses, and none may start later than
``max_pulse_delay_ms`` after its present (the edge log is host monotonic
time, exact). Run: ``python -m benchmarks.bridge_faults [--json]``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from benchmarks.bridge_edge import FRAME_PERIOD_NS, _edge_host_ns
from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus


def _pulse_for(client, seconds: float, first: int, out: dict) -> int:
    n = int(seconds * 120)
    start = time.monotonic_ns()
    for k in range(first, first + n):
        dt = start + (k - first) * FRAME_PERIOD_NS - time.monotonic_ns()
        if dt > 0:
            time.sleep(dt / 1e9)
        t = time.monotonic_ns()
        out[k] = (t, client.send_pulse(k))
    return first + n


def run(hang_s: float, max_delay_ms: float, heartbeat_ms: int) -> dict:
    from firmware_bridge import messages as m
    from firmware_bridge.cli_device import firmware_binary

    binary = firmware_binary("host")
    with tempfile.TemporaryDirectory() as tmp:
        edges_path = Path(tmp) / "edges.csv"
        proc = subprocess.Popen([str(binary), "--monotonic-clock", "--edges", str(edges_path)],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        sent: dict[int, tuple[int, PulseStatus]] = {}
        faults = {}
        try:
            client = SyncClient(proc.stdout.readline().strip(), config=m.Config(heartbeat_ms=heartbeat_ms),
                                max_pulse_delay_ms=max_delay_ms).open()
            acks, missing, events = {}, [], []
            k = _pulse_for(client, 1.0, 0, sent)
            faults["hang"] = time.monotonic_ns()
            os.kill(proc.pid, signal.SIGSTOP)
            timer = threading.Timer(hang_s, os.kill, (proc.pid, signal.SIGCONT))
            timer.start()
            k = _pulse_for(client, hang_s + 2.0, k, sent)
            faults["reboot"] = time.monotonic_ns()
            os.kill(proc.pid, signal.SIGUSR1)
            k = _pulse_for(client, 2.0, k, sent)
            deadline = time.monotonic() + 2
            while client.counters()["pending_acks"] and time.monotonic() < deadline:
                time.sleep(0.01)
            acks = {a.frame_id: a for a in client.drain_acks()}
            missing = client.drain_missing()
            events = client.drain_link_events()
            counters = client.counters()
            client.close()
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGCONT)
                proc.terminate()
            proc.wait(5)
        rows = [line.split(",") for line in edges_path.read_text().split()]
    rising = [int(t) for t, level in rows if level == "1"]
    acked_edges = {a.device_us % (1 << 32): fid for fid, a in acks.items()}
    late = []
    for t in rising:
        fid = acked_edges.get(t)
        if fid is not None:
            late.append((_edge_host_ns(t, sent[fid][0]) - sent[fid][0]) / 1e3)
    statuses = collections.Counter(st.name.lower() for _, st in sent.values())
    return {
        "frames": k, "immediate": dict(statuses), "acked": len(acks),
        "later": dict(collections.Counter(p.status.name.lower() for p in missing)),
        "unaccounted": k - len(acks) - len(missing) - (k - statuses["sent"]),
        "edges_on_wire": len(rising), "edges_not_acked": sum(1 for t in rising if t not in acked_edges),
        "edge_minus_present_us_max": max(late) if late else None, "max_pulse_delay_ms": max_delay_ms,
        "events": [{"kind": e.kind.value, "first_frame_id": e.first_frame_id,
                    "after_fault_ms": round((e.host_ns - max((t for t in faults.values() if t <= e.host_ns),
                                                              default=e.host_ns)) / 1e6, 1),
                    "detail": e.detail} for e in events],
        "device_errors": counters["device_errors"], "hang_s": hang_s, "heartbeat_ms": heartbeat_ms,
        "loadavg": os.getloadavg(),
    }


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog=argv[0] if argv else "bridge_faults", description=__doc__.split("\n")[0])
    p.add_argument("--hang-s", type=float, default=4.0)
    p.add_argument("--max-delay-ms", type=float, default=4.0)
    p.add_argument("--heartbeat-ms", type=int, default=100)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv[1:])
    res = run(args.hang_s, args.max_delay_ms, args.heartbeat_ms)
    print(json.dumps(res, indent=2) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(["bridge_faults", *sys.argv[1:]]))
