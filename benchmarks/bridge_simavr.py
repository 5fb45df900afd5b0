"""Sync-device round trips in simulated time: the real AVR firmware in simavr.

Runs ``vpigeon-simavr`` (ATmega328P at 16 MHz, UART at 500 kbaud) with its
UART byte log and sync-pin edge log, sends PINGs and PULSEs one at a time
over the pty and measures, in simulated microseconds (cycles / 16):

- ``ping_pong``: first byte of a PING handed to the simulated UART -> last
  byte (delimiter) of its PONG written by the firmware to the UART;
- ``pulse_ack``: the same for PULSE -> ACK;
- ``pulse_edge``: first byte of a PULSE handed to the UART -> the sync pin's
  leading edge (includes the firmware's fixed 100 µs lead);
- ``device_turnaround``: PONG.t_tx_us - PONG.t_rx_us, the firmware's own
  PING processing time (delimiter received -> PONG queued).

Wire time is part of every figure: at 500 kbaud a byte takes 20 µs, a PING
frame is 10 bytes, a PONG 18, a PULSE 12, an ACK 14. Host and pty latency are
not (see ``benchmarks/bridge_pty.py`` for host wall-clock figures).
"""

from __future__ import annotations

import argparse
import bisect
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import serial

from firmware_bridge import messages as m
from firmware_bridge.codec import FrameDecoder, FrameError, decode_frame
from vpigeon.cliutil import ArgumentParser

FW_DIR = Path(__file__).resolve().parents[1] / "firmware_bridge" / "firmware"
CYCLES_PER_US = 16


def _parser(prog: str) -> argparse.ArgumentParser:
    p = ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    p.add_argument("--pings", type=int, default=200)
    p.add_argument("--pulses", type=int, default=200)
    p.add_argument("--binary", type=Path, default=FW_DIR / "build" / "vpigeon-simavr")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return p


def _frames(log_rows: list[tuple[int, str, int]], direction: str) -> list[tuple[int, int, object]]:
    """(first-byte cycle, delimiter cycle, message) for each good frame in one direction."""
    out, buf, first = [], bytearray(), None
    for cycle, d, byte in log_rows:
        if d != direction:
            continue
        if byte:
            first = cycle if not buf else first
            buf.append(byte)
            continue
        if buf:
            try:
                out.append((first, cycle, m.decode_payload(decode_frame(bytes(buf))).message))
            except (FrameError, m.MessageError):
                pass
        buf.clear()
    return out


def _stats_us(cycles: list[int]) -> dict:
    a = np.asarray(cycles, dtype=np.float64) / CYCLES_PER_US
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "min": float(a.min()), "max": float(a.max())}


def _exchange(port: serial.Serial, dec: FrameDecoder, message, seq: int, want: type, timeout_s: float = 1.0) -> None:
    port.write(m.encode(message, seq))
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for payload in dec.feed(port.read(max(1, port.in_waiting))):
            if isinstance(m.decode_payload(payload).message, want):
                return
    raise TimeoutError(f"no {want.__name__} for {message}")


def drive(path: str, pings: int, pulses: int) -> None:
    """Talk to the device: HELLO, CONFIG, then one request at a time."""
    with serial.Serial(path, timeout=0.01) as port:
        dec = FrameDecoder(synced=False)
        seq = 0
        for _ in range(50):
            try:
                _exchange(port, dec, m.Hello(), seq, m.Info, timeout_s=0.1)
                break
            except TimeoutError:
                seq += 1
        seq += 1
        _exchange(port, dec, m.Config(pulse_width_us=500, heartbeat_ms=0, host_timeout_ms=0), seq, m.ConfigAck)
        for i in range(pings):
            seq += 1
            _exchange(port, dec, m.Ping(i), seq & 0xFF, m.Pong)
            time.sleep(0.002)
        for i in range(pulses):
            seq += 1
            _exchange(port, dec, m.Pulse(i, 0), seq & 0xFF, m.AckMask)
            time.sleep(0.002)


def analyse(uart_log: Path, edges_log: Path) -> dict:
    rows = []
    for line in uart_log.read_text().split():
        c, d, b = line.split(",")
        rows.append((int(c), d, int(b)))
    rx, tx = _frames(rows, "rx"), _frames(rows, "tx")
    rises = [int(c) for c, level in (ln.split(",") for ln in edges_log.read_text().split()) if level == "1"]
    pings = [(f, msg.token) for f, _, msg in rx if isinstance(msg, m.Ping)]
    pongs = {msg.token: (d, msg) for _, d, msg in tx if isinstance(msg, m.Pong)}
    pulses = [(f, d, msg.frame_id) for f, d, msg in rx if isinstance(msg, m.Pulse)]
    acks = {msg.frame_id: d for _, d, msg in tx if isinstance(msg, (m.Ack, m.AckMask))}
    ping_pong = [pongs[tok][0] - f for f, tok in pings if tok in pongs]
    turnaround = [(p.t_tx_us - p.t_rx_us) * CYCLES_PER_US for _, p in pongs.values()]
    pulse_ack = [acks[fid] - f for f, _, fid in pulses if fid in acks]
    pulse_edge = []
    for f, _, _ in pulses:  # the first leading edge after the PULSE's first byte
        k = bisect.bisect_right(rises, f)
        if k < len(rises):
            pulse_edge.append(rises[k] - f)
    return {"ping_pong_us": _stats_us(ping_pong), "pulse_ack_us": _stats_us(pulse_ack),
            "pulse_edge_us": _stats_us(pulse_edge), "device_turnaround_us": _stats_us(turnaround),
            "edges": len(rises), "pulses": len(pulses)}


def run(binary: Path, pings: int, pulses: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        uart_log, edges_log = Path(tmp) / "uart.csv", Path(tmp) / "edges.csv"
        proc = subprocess.Popen([str(binary), "--uart-log", str(uart_log), "--edges", str(edges_log)],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            drive(proc.stdout.readline().strip(), pings, pulses)
            time.sleep(0.05)
        finally:
            proc.terminate()
            proc.wait(10)
        return analyse(uart_log, edges_log)


def main(argv: list[str]) -> int:
    args = _parser(argv[0] if argv else "bridge_simavr").parse_args(argv[1:])
    if not args.binary.exists():
        print(f"error: {args.binary} not found; build it with: make -C {FW_DIR} simavr")
        return 2
    res = run(args.binary, args.pings, args.pulses)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print("simulated time, ATmega328P @ 16 MHz, UART 500 kbaud (wire time included)")
    print(f"{'what':18s} {'n':>5s} {'p50 us':>9s} {'p99 us':>9s} {'min us':>9s} {'max us':>9s}")
    for what in ("ping_pong_us", "pulse_ack_us", "pulse_edge_us", "device_turnaround_us"):
        s = res[what]
        if s["n"]:
            print(f"{what[:-3]:18s} {s['n']:5d} {s['p50']:9.1f} {s['p99']:9.1f} {s['min']:9.1f} {s['max']:9.1f}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(["bridge_simavr", *sys.argv[1:]]))
