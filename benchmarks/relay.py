"""A byte-corrupting relay between a serial port (a pty) and the program that opens it: a noisy cable.

``python -m benchmarks.relay DEVICE_PATH [--seed N] [--fifo P]`` opens
``DEVICE_PATH`` (e.g. the C host build's pty), makes a pty of its own and
prints that pty's path on its first stdout line; bytes are copied both ways
unchanged until a command on stdin asks for noise:

``corrupt SECONDS PROBABILITY``
    for the next ``SECONDS``, every byte in either direction has one random
    bit flipped with ``PROBABILITY`` (seeded, one generator per direction);
``stats``
    print one JSON line of counters: bytes copied and bytes flipped per
    direction (``to_device``, ``to_host``), bytes dropped because the far
    side's buffer was full.

Like a USB-serial bridge, the relay never blocks: bytes a full buffer will
not take are dropped (counted). It holds its own pty's slave side open, so
the program on the other side can close and reopen the port. When the device
side hangs up (the host build exited: an unplug) the relay exits and its pty
goes with it, so the program on the other side sees the port vanish. Run at
SCHED_FIFO ``P`` (it stands in for hardware, the cable and its bridge chip).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import select
import sys
import time
import tty

READ_MAX = 4096
FLIP_BITS = tuple(1 << b for b in range(8))


class Noise:
    """Seeded bit flips for one direction while a burst lasts (host monotonic ns)."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.until_ns, self.probability = 0, 0.0
        self.copied = self.flipped = self.dropped = 0

    def burst(self, now_ns: int, seconds: float, probability: float) -> None:
        self.until_ns, self.probability = now_ns + int(seconds * 1e9), float(probability)

    def apply(self, data: bytes, now_ns: int) -> bytes:
        """``data`` with one bit flipped in each byte the burst hits (unchanged outside a burst)."""
        self.copied += len(data)
        if now_ns >= self.until_ns or self.probability <= 0:
            return data
        out, rng, p = bytearray(data), self.rng, self.probability
        for i in range(len(out)):
            if rng.random() < p:
                out[i] ^= rng.choice(FLIP_BITS)
                self.flipped += 1
        return bytes(out)

    def as_dict(self) -> dict:
        return {"copied": self.copied, "flipped": self.flipped, "dropped": self.dropped}


def _open_raw(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    return fd


def _write_or_drop(fd: int, data: bytes, noise: Noise) -> None:
    try:
        n = os.write(fd, data)
    except BlockingIOError:
        n = 0
    noise.dropped += len(data) - n


def _command(line: str, noise: dict[str, Noise]) -> bool:
    """Apply one stdin command; False on ``quit`` or end of input."""
    words = line.split()
    if not words or words[0] == "quit":
        return False
    if words[0] == "corrupt" and len(words) == 3:
        now = time.monotonic_ns()
        for n in noise.values():
            n.burst(now, float(words[1]), float(words[2]))
    elif words[0] == "stats":
        print(json.dumps({k: n.as_dict() for k, n in noise.items()}), flush=True)
    else:
        print(json.dumps({"error": f"unknown command {line.strip()!r}"}), flush=True)
    return True


def serve(device_fd: int, master_fd: int, noise: dict[str, Noise], commands) -> None:
    """Copy bytes both ways until the device hangs up or the commands end."""
    buf = b""
    cmd_fd = commands.fileno()
    while True:
        ready, _, _ = select.select([device_fd, master_fd, cmd_fd], [], [], 1.0)
        now = time.monotonic_ns()
        if master_fd in ready:
            try:
                data = os.read(master_fd, READ_MAX)
            except (BlockingIOError, OSError):
                data = b""
            if data:
                _write_or_drop(device_fd, noise["to_device"].apply(data, now), noise["to_device"])
        if device_fd in ready:
            try:
                data = os.read(device_fd, READ_MAX)
            except BlockingIOError:
                data = b""
            except OSError:
                return  # EIO: the device side is gone (unplugged)
            if not data:
                return
            _write_or_drop(master_fd, noise["to_host"].apply(data, now), noise["to_host"])
        if cmd_fd in ready:
            chunk = os.read(cmd_fd, 1024)
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                if not _command(line.decode(errors="replace"), noise):
                    return


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog=argv[0], description=__doc__.split("\n")[0])
    p.add_argument("device", help="the serial port / pty to relay to")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority of the relay (0: leave it)")
    args = p.parse_args(argv[1:])
    if args.fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
    device_fd = _open_raw(args.device)
    master_fd, slave_fd = os.openpty()
    tty.setraw(slave_fd)
    os.set_blocking(master_fd, False)
    noise = {"to_device": Noise(args.seed * 2 + 1), "to_host": Noise(args.seed * 2 + 2)}
    print(os.ttyname(slave_fd), flush=True)
    try:
        serve(device_fd, master_fd, noise, sys.stdin)
    finally:
        print(json.dumps({k: n.as_dict() for k, n in noise.items()}), flush=True)
        for fd in (master_fd, slave_fd, device_fd):
            os.close(fd)
    return 0


if __name__ == "__main__":
    sys.exit(main(["relay", *sys.argv[1:]]))
