"""Sync-device benchmark: host->device->host round trips and the CPU cost of ``send_pulse``.

Targets (each skipped with a note when unavailable):

- ``fw-host-pty``: the C firmware's host build (``vpigeon-fw-host``) behind a pty;
- ``fw-simavr-pty``: the real AVR ELF in simavr (``vpigeon-simavr``, paced to
  real time), its UART bridged to a pty: host wall-clock figures, and the same
  exchanges in *simulated* time from its ``--uart-log`` (first byte of the
  request into the AVR's UART -> last byte of the reply out of it, 16 MHz cycles);
- ``sim-pty``: the Python simulated device behind a pty (``PtyDeviceServer``);
- ``sim``: the in-process ``sim://`` device (no link latency configured).

For each target it reports, in µs:

- ``ping_rtt``: PING written -> PONG decoded on the host (h3 - h0, device
  turnaround included), ``--pings`` exchanges 2 ms apart;
- ``pulse_ack``: ``send_pulse`` -> its ACK decoded by the reader thread
  (write, link, device, link, reader), ``--pulses`` pulses at 120 Hz.

``pulse_to_edge`` (the frame-locked pulse, issue 13 item 4): the C
firmware's host build on a pty with ``--monotonic-clock`` (its device clock
*is* CLOCK_MONOTONIC, so its own edge log reads as host time, exactly), a
``SCHED_FIFO`` thread (``--fifo``) that at each 120 Hz deadline takes a
"present" timestamp and calls ``send_pulse`` at once, as the rig loop will;
``--edge-frames`` frames. Reported in µs (``median_us``, ``p99_us``,
``p99_9_us``, ``max_us``): leading edge (edge log) minus the present
timestamp; ``pulse_to_edge_ack``: the same edge from its ACK mapped by the
clock sync; ``send_pulse_call``: how long the call took in the loop thread;
``statuses``: each immediate outcome; ``pty_one_way``: the bare pty under
the same load (a FIFO thread writes, a reader process with the device's
priority wakes), the kernel's share. ``--load N`` runs N ``yes > /dev/null``
burners meanwhile, ``--sync-fifo`` / ``--device-fifo`` give the reader
thread / the host-build process SCHED_FIFO priorities (0 = SCHED_OTHER). The
load average is reported with the figures.

and, once, the CPU time of ``send_pulse`` in the calling (loop) thread, from
``time.thread_time_ns`` over ``--calls`` calls: with a connected device
and with no device (every call returns ``NO_DEVICE``).
The machine is shared: compare figures within one run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from firmware_bridge import messages as m
from firmware_bridge.codec import FrameError, decode_frame
from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus
from firmware_bridge.simserve import PtyDeviceServer
from firmware_bridge.transports.sim import SimTransport
from vpigeon.cliutil import ArgumentParser

from benchmarks.bridge_edge import print_edges, pulse_to_edge



def _parser(prog: str) -> argparse.ArgumentParser:
    p = ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    p.add_argument("--pings", type=int, default=500)
    p.add_argument("--pulses", type=int, default=240)
    p.add_argument("--calls", type=int, default=100_000)
    p.add_argument("--edge-frames", type=int, default=2400, help="frames of the pulse -> edge run (0: skip it)")
    p.add_argument("--load", type=int, default=0, help="`yes > /dev/null` burners during the pulse -> edge run")
    p.add_argument("--fifo", type=int, default=50, help="SCHED_FIFO priority of the pulsing thread (0: none)")
    p.add_argument("--sync-fifo", type=int, default=0, help="SCHED_FIFO priority of the reader thread (0: none)")
    p.add_argument("--device-fifo", type=int, default=0, help="SCHED_FIFO priority of the host build (0: none)")
    p.add_argument("--switch-interval-s", type=float, default=0.0005, help="sys.setswitchinterval while pulsing")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return p


def _stats_us(values_ns: list[int]) -> dict:
    a = np.asarray(values_ns, dtype=np.float64) / 1e3
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "min": float(a.min()), "max": float(a.max())}


def measure_link(url_or_transport, pings: int, pulses: int) -> dict:
    """Round trips over one connected device."""
    with SyncClient(url_or_transport, ping_interval_s=3600) as client:
        samples = client.ping(pings, interval_s=0.002)
        rtt_ns = [s.h3_ns - s.h0_ns for s in samples]
        sent_ns = {}
        for i in range(pulses):
            sent_ns[i] = time.monotonic_ns()
            client.send_pulse(i)
            time.sleep(1 / 120)
        deadline = time.monotonic() + 2
        while client.counters()["pending_acks"] and time.monotonic() < deadline:
            time.sleep(0.01)
        acks = client.drain_acks()
        missing = client.drain_missing()
    return {"ping_rtt_us": _stats_us(rtt_ns),
            "pulse_ack_us": _stats_us([a.rx_host_ns - sent_ns[a.frame_id] for a in acks]),
            "acked": len(acks), "pulses": pulses,
            "missing": {st.name.lower(): sum(1 for p in missing if p.status is st) for st in {p.status for p in missing}}}


def send_pulse_cpu_ns(calls: int, connected: bool) -> float:
    """Mean thread CPU ns per ``send_pulse`` call in this thread (connected: every call SENT)."""
    tr = SimTransport("sim://?reconnect_ms=3600000&rx_queue_frames=128")
    if not connected:
        tr.unplug()
    client = SyncClient(tr, ping_interval_s=3600).open(wait=connected)
    want = PulseStatus.SENT if connected else PulseStatus.NO_DEVICE
    try:
        cpu_ns, done = 0, 0
        while done < calls + 1000:  # the first 1000: warm-up
            batch = min(100, calls + 1000 - done)
            t0 = time.thread_time_ns()
            for i in range(done, done + batch):
                client.send_pulse(i)
            if done >= 1000:
                cpu_ns += time.thread_time_ns() - t0
            done += batch
            deadline = time.monotonic() + 5
            while connected and client.counters()["pending_acks"] and time.monotonic() < deadline:
                time.sleep(0.001)  # the device answers the batch (not timed)
        assert client.counters()["pulses_" + want.name.lower()] == calls + 1000, client.counters()
        return cpu_ns / calls
    finally:
        client.close()


def _firmware_target(kind: str, pings: int, pulses: int) -> dict:
    """Run the firmware engineer's ``host`` or ``simavr`` binary on a pty and measure over it."""
    from firmware_bridge.cli_device import firmware_binary
    from vpigeon.errors import DeviceError

    try:
        binary = firmware_binary(kind)
    except DeviceError as exc:
        return {"skipped": str(exc)}
    proc = subprocess.Popen([str(binary)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        path = proc.stdout.readline().strip()
        return {"url": path, **measure_link(path, pings, pulses)}
    finally:
        proc.terminate()
        proc.wait(5)


def uart_log_frames(path: Path, direction: str) -> list[tuple[int, int, object]]:
    """Frames in a vpigeon-simavr ``--uart-log`` (``cycle,dir,byte``): ``[(first_cycle, last_cycle, message)]``."""
    out, buf, first = [], bytearray(), 0
    for line in path.read_text().split():
        cycle, d, byte = line.split(",")
        if d != direction:
            continue
        if int(byte):
            first = first if buf else int(cycle)
            buf.append(int(byte))
            continue
        if buf:
            try:
                out.append((first, int(cycle), m.decode_payload(decode_frame(bytes(buf))).message))
            except (FrameError, m.MessageError):
                pass
        buf.clear()
    return out


def simavr_simulated_round_trips(log: Path, f_cpu_hz: float = 16e6) -> dict:
    """Request's first byte into the AVR -> reply's last byte out of it, in simulated µs."""
    rx, tx = uart_log_frames(log, "rx"), uart_log_frames(log, "tx")
    ping_at = {msg.token: first for first, _, msg in rx if isinstance(msg, m.Ping)}
    pulse_at = {msg.frame_id: first for first, _, msg in rx if isinstance(msg, m.Pulse)}
    ping_rtt = [(last - ping_at[msg.token]) for _, last, msg in tx if isinstance(msg, m.Pong) and msg.token in ping_at]
    ack_rtt = [(last - pulse_at[msg.frame_id]) for _, last, msg in tx
               if isinstance(msg, (m.Ack, m.AckMask)) and msg.frame_id in pulse_at]
    to_ns = 1e9 / f_cpu_hz
    return {"ping_rtt_us": _stats_us([c * to_ns for c in ping_rtt]),
            "pulse_ack_us": _stats_us([c * to_ns for c in ack_rtt])}


def _simavr_target(pings: int, pulses: int) -> dict:
    """The AVR ELF in simavr: host wall-clock figures, plus the same round trips in simulated time."""
    from firmware_bridge.cli_device import firmware_binary
    from vpigeon.errors import DeviceError

    try:
        binary = firmware_binary("simavr")
    except DeviceError as exc:
        return {"skipped": str(exc)}
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "uart.csv"
        proc = subprocess.Popen([str(binary), "--uart-log", str(log)], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        try:
            path = proc.stdout.readline().strip()
            res = {"url": path, **measure_link(path, pings, pulses)}
        finally:
            proc.terminate()
            proc.wait(5)
        res["simulated"] = simavr_simulated_round_trips(log)
    return res


def run(pings: int, pulses: int, calls: int) -> dict:
    out: dict = {"targets": {}}
    out["targets"]["fw-host-pty"] = _firmware_target("host", pings, pulses)
    out["targets"]["fw-simavr-pty"] = _simavr_target(pings, pulses)
    with PtyDeviceServer("sim://") as server:
        out["targets"]["sim-pty"] = {"url": server.path, **measure_link(server.path, pings, pulses)}
    out["targets"]["sim"] = {"url": "sim://", **measure_link("sim://", pings, pulses)}
    out["send_pulse_cpu_ns"] = {"connected": send_pulse_cpu_ns(calls, True),
                                "no_device": send_pulse_cpu_ns(calls, False), "calls": calls}
    return out


def _print_table(res: dict) -> None:
    print(f"{'target':14s} {'what':10s} {'n':>5s} {'p50 us':>9s} {'p99 us':>9s} {'max us':>9s}")
    for name, t in res["targets"].items():
        if "skipped" in t:
            print(f"{name:14s} skipped: {t['skipped']}")
            continue
        for what in ("ping_rtt_us", "pulse_ack_us"):
            s = t[what]
            print(f"{name:14s} {what[:-3]:10s} {s['n']:5d} {s['p50']:9.1f} {s['p99']:9.1f} {s['max']:9.1f}")
    sim = res["targets"].get("fw-simavr-pty", {}).get("simulated")
    if sim:
        for what in ("ping_rtt_us", "pulse_ack_us"):
            s = sim[what]
            if s["n"]:
                print(f"{'simavr (sim)':14s} {what[:-3]:10s} {s['n']:5d} {s['p50']:9.1f} {s['p99']:9.1f} "
                      f"{s['max']:9.1f}   (simulated time, AVR UART in -> out)")
    c = res["send_pulse_cpu_ns"]
    print(f"send_pulse CPU per call (thread_time, {c['calls']} calls): connected {c['connected'] / 1e3:.2f} us, "
          f"no device {c['no_device'] / 1e3:.2f} us")
    print_edges(res)


def main(argv: list[str]) -> int:
    args = _parser(argv[0] if argv else "bridge_pty").parse_args(argv[1:])
    res = run(args.pings, args.pulses, args.calls)
    if args.edge_frames:
        res.update(pulse_to_edge(args.edge_frames, args.load, args.fifo, args.sync_fifo, args.device_fifo,
                                 args.switch_interval_s))
    print(json.dumps(res, indent=2)) if args.json else _print_table(res)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(["bridge_pty", *sys.argv[1:]]))
