"""Why the soak saw pulses later than ``max_pulse_delay_ms``: the clock sync's bias, reproduced alone.

The C host build with ``--monotonic-clock`` (its clock *is* host
CLOCK_MONOTONIC, so the sync client's host -> device mapping can be checked
exactly) is pulsed at 120 Hz by a FIFO 50 thread, while two SCHED_FIFO 45
processes burn the CPUs for ``--burn-ms`` right after every frame (as the
rig's llvmpipe render threads do after each present). Bytes written then wait
for the kernel's pty flush work (an ordinary-priority kworker) until the burn
ends; replies travel after it. Run twice: PINGs carried by the pulse writes
(``portwriter.PING_MODE = "with_pulse"``, the first design) and PINGs written
alone by the reader thread late in each frame (``"between_frames"``, the
default now). Printed: the mapping error
``to_device_us(now) - now`` (ms), which is how late the PULSE_BY deadline
is, and the pulses refused LATE. Needs SCHED_FIFO (root or CAP_SYS_NICE).

Run: ``python -m benchmarks.soak_clock_bias [--seconds 25] [--burn-ms 3]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

FRAME_NS = 1_000_000_000 // 120
_HOG = """
import os, time
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(45))
T, burn = {period}, {burn}
k = time.monotonic_ns() // T + 1
while True:
    t = k * T
    d = t - time.monotonic_ns()
    if d > 0:
        time.sleep(d / 1e9)
    while time.monotonic_ns() < t + burn:
        pass
    k += 1
"""


def _mapping_error_ms(client) -> float | None:
    now = time.monotonic_ns()
    dev = client.clock_sync.to_device_us(now)
    if dev < 0:
        return None
    d = (dev - now // 1000) % (1 << 32)
    return (d - (1 << 32) if d >= 1 << 31 else d) / 1e3


def run(handoff: bool, seconds: float, burn_ms: float) -> dict:
    """One run; returns the mapping error stats (ms) and the client's counters of interest."""
    import firmware_bridge.portwriter as pw
    from firmware_bridge.cli_device import firmware_binary
    from firmware_bridge.host import SyncClient
    saved = pw.PING_MODE
    pw.PING_MODE = "with_pulse" if handoff else "between_frames"
    fw = subprocess.Popen(["chrt", "-f", "70", str(firmware_binary("host")), "--monotonic-clock"],
                          stdout=subprocess.PIPE, text=True)
    hogs, errors = [], []
    try:
        client = SyncClient(fw.stdout.readline().strip(), ping_interval_s=0.25).open()
        os.sched_setscheduler(client.link.reader_native_id, os.SCHED_FIFO, os.sched_param(30))
        hogs = [subprocess.Popen([sys.executable, "-c", _HOG.format(period=FRAME_NS, burn=int(burn_ms * 1e6))])
                for _ in range(2)]
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        k, end = time.monotonic_ns() // FRAME_NS + 1, time.monotonic() + seconds
        while time.monotonic() < end:
            dt = k * FRAME_NS + 100_000 - time.monotonic_ns()
            if dt > 0:
                time.sleep(dt / 1e9)
            client.send_pulse(k)
            k += 1
            if k % 60 == 0 and (e := _mapping_error_ms(client)) is not None:
                errors.append(e)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        c = client.counters()
        client.close()
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        pw.PING_MODE = saved
        for h in hogs:
            h.kill()
        fw.terminate()
        fw.wait(5)
    a = np.abs(np.asarray(errors))
    return {"handoff": handoff, "median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
            "max_ms": float(a.max()), "pings_with_pulse": c["pings_with_pulse"], "pings_alone": c["pings_sent"],
            "late": c["missing_late"], "acked": c["acked"]}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog=argv[0], description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=25.0)
    p.add_argument("--burn-ms", type=float, default=3.0)
    args = p.parse_args(argv[1:])
    for handoff in (True, False):
        r = run(handoff, args.seconds, args.burn_ms)
        print(f"PINGs {'carried by pulse writes' if handoff else 'written alone':24s} deadline error: median "
              f"{r['median_ms']:.3f} p90 {r['p90_ms']:.3f} max {r['max_ms']:.3f} ms; pings with pulse "
              f"{r['pings_with_pulse']}, alone {r['pings_alone']}; refused LATE {r['late']}, ACKED {r['acked']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(["soak_clock_bias", *sys.argv[1:]]))
