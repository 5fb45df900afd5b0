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
  (enqueue, writer thread, link, device, link, reader), ``--pulses`` pulses
  at 120 Hz.

and, once, the CPU time of ``send_pulse`` in the calling (loop) thread, from
``time.thread_time_ns`` over ``--calls`` calls: with a connected device
(writer draining) and with no device (every call drops the oldest entry).
The machine is shared: compare figures within one run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from firmware_bridge import messages as m
from firmware_bridge.codec import FrameError, decode_frame
from firmware_bridge.host import SyncClient
from firmware_bridge.simserve import PtyDeviceServer
from firmware_bridge.transports.sim import SimTransport
from vpigeon.cliutil import ArgumentParser

def _parser(prog: str) -> argparse.ArgumentParser:
    p = ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    p.add_argument("--pings", type=int, default=500)
    p.add_argument("--pulses", type=int, default=240)
    p.add_argument("--calls", type=int, default=100_000)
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
    with SyncClient(url_or_transport, ping_interval_s=3600, stale_ms=0) as client:
        samples = client.ping(pings, interval_s=0.002)
        rtt_ns = [s.h3_ns - s.h0_ns for s in samples]
        sent_ns = {}
        for i in range(pulses):
            sent_ns[i] = time.monotonic_ns()
            client.send_pulse(i)
            time.sleep(1 / 120)
        deadline = time.monotonic() + 2
        while client.acks.acked < pulses and time.monotonic() < deadline:
            time.sleep(0.01)
        acks = client.drain_acks()
    return {"ping_rtt_us": _stats_us(rtt_ns),
            "pulse_ack_us": _stats_us([a.rx_host_ns - sent_ns[a.frame_id] for a in acks]),
            "acked": len(acks), "pulses": pulses}


def send_pulse_cpu_ns(calls: int, connected: bool) -> float:
    """Mean thread CPU ns per ``send_pulse`` call in this thread."""
    tr = SimTransport("sim://?reconnect_ms=3600000")
    if not connected:
        tr.unplug()
    client = SyncClient(tr, stale_ms=0).open(wait=connected)
    try:
        for i in range(1000):  # warm up
            client.send_pulse(i)
        t0 = time.thread_time_ns()
        for i in range(calls):
            client.send_pulse(i)
        return (time.thread_time_ns() - t0) / calls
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
               if isinstance(msg, m.Ack) and msg.frame_id in pulse_at]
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
                                "no_device_dropping": send_pulse_cpu_ns(calls, False), "calls": calls}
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
          f"no device (drop-oldest) {c['no_device_dropping'] / 1e3:.2f} us")


def main(argv: list[str]) -> int:
    args = _parser(argv[0] if argv else "bridge_pty").parse_args(argv[1:])
    res = run(args.pings, args.pulses, args.calls)
    print(json.dumps(res, indent=2)) if args.json else _print_table(res)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(["bridge_pty", *sys.argv[1:]]))
