"""The soak's sync device: the C host build behind a noisy cable, on a stable symlink that survives a replug.

:class:`PluggableDevice` plays a USB sync device as the daemon sees it:
``vpigeon-fw-host --monotonic-clock --edges FILE`` (one process per plug-in,
each with its own edge log), a :mod:`benchmarks.relay` in front of it (the
cable: it can corrupt bytes), and a symlink the daemon's URL names (like
``/dev/serial/by-id/...``): plugging in starts both and points the symlink
at the relay's pty; unplugging removes the symlink and ends the host build
(the relay follows, so the daemon's open port goes away). Both run at
SCHED_FIFO ``fifo``: they stand in for a microcontroller and its USB bridge,
which the host's load never preempts. Faults: :meth:`unplug` /
:meth:`plug`, :meth:`hang` (SIGSTOP ... SIGCONT), :meth:`reboot` (SIGUSR1,
the reset button: the board keeps its port), :meth:`corrupt` (a burst of
bit flips in both directions).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from vpigeon.errors import DeviceError


@dataclasses.dataclass
class Instance:
    """One plug-in of the device: its processes, edge log and lifetime (host monotonic ns)."""

    index: int
    edges_path: Path
    firmware: subprocess.Popen
    relay: subprocess.Popen | None
    plugged_ns: int
    unplugged_ns: int = -1
    relay_stats: dict = dataclasses.field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"index": self.index, "edges": str(self.edges_path), "plugged_ns": self.plugged_ns,
                "unplugged_ns": self.unplugged_ns, "firmware_pid": self.firmware.pid,
                "firmware_exit": self.firmware.returncode, "relay": self.relay_stats}


def _read_path(proc: subprocess.Popen, what: str) -> str:
    line = proc.stdout.readline().strip()
    if not line.startswith("/"):
        proc.kill()
        raise DeviceError(f"{what} did not print a pty path (got {line!r})",
                          hint="rebuild it: make -C firmware_bridge/firmware host")
    return line


class PluggableDevice:
    """The host build + relay behind ``link_path``; see the module docstring.

    Parameters
    ----------
    binary : Path
        ``vpigeon-fw-host``.
    workdir : Path
        Edge logs go here (``edges-N.csv``).
    link_path : Path
        The stable name the daemon opens.
    fifo : int
        SCHED_FIFO priority of the host build and the relay (0: ordinary scheduling).
    seed : int
        Seeds the relays' bit flips (instance N uses ``seed + N``).
    relay : bool
        False: the symlink names the host build's own pty (one pty hop less each way; no corruption).
    """

    def __init__(self, binary: Path, workdir: Path, link_path: Path, fifo: int = 0, seed: int = 0,
                 relay: bool = True):
        self.binary, self.workdir, self.link_path = Path(binary), Path(workdir), Path(link_path)
        self.fifo, self.seed, self.use_relay = int(fifo), int(seed), bool(relay)
        self.instances: list[Instance] = []
        self.current: Instance | None = None

    def _spawn(self, cmd: list[str], **kw) -> subprocess.Popen:
        if self.fifo:
            cmd = ["chrt", "-f", str(self.fifo), *cmd]
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, **kw)

    def plug(self) -> Instance:
        """Power the device up and point the stable name at it."""
        if self.current is not None:
            return self.current
        k = len(self.instances)
        edges = self.workdir / f"edges-{k}.csv"
        fw = self._spawn([str(self.binary), "--monotonic-clock", "--edges", str(edges)])
        fw_path = _read_path(fw, str(self.binary))
        relay, port = None, fw_path
        if self.use_relay:
            relay = self._spawn([sys.executable, "-m", "benchmarks.relay", fw_path, "--seed", str(self.seed + k)],
                                stdin=subprocess.PIPE)
            port = _read_path(relay, "benchmarks.relay")
        tmp = self.link_path.with_name(self.link_path.name + ".new")
        tmp.unlink(missing_ok=True)
        os.symlink(port, tmp)
        os.replace(tmp, self.link_path)  # atomic: the name appears pointing at the new port
        self.current = Instance(k, edges, fw, relay, time.monotonic_ns())
        self.instances.append(self.current)
        return self.current

    def unplug(self) -> int:
        """Pull the cable: the name vanishes, the board loses power. Returns the host ns of the pull."""
        inst = self.current
        if inst is None:
            return -1
        self.current = None
        t = time.monotonic_ns()
        self.link_path.unlink(missing_ok=True)
        _cont(inst.firmware)
        inst.firmware.terminate()  # its exit path lets the edges due by now happen, drops the rest
        inst.unplugged_ns = t
        try:
            inst.firmware.wait(5)
        except subprocess.TimeoutExpired:
            inst.firmware.kill()
            inst.firmware.wait(5)
        if inst.relay is not None:
            inst.relay_stats = _relay_stats(inst.relay)
        return t

    def hang_start(self) -> int:
        """Freeze the board (SIGSTOP); returns the host ns."""
        t = time.monotonic_ns()
        os.kill(self.current.firmware.pid, signal.SIGSTOP)
        return t

    def hang_end(self) -> int:
        t = time.monotonic_ns()
        os.kill(self.current.firmware.pid, signal.SIGCONT)
        return t

    def reboot(self) -> int:
        """Press the reset button (SIGUSR1; the port stays open); returns the host ns."""
        t = time.monotonic_ns()
        os.kill(self.current.firmware.pid, signal.SIGUSR1)
        return t

    def corrupt(self, seconds: float, probability: float) -> int:
        """A burst of bit flips on the cable, both directions; returns the host ns it starts."""
        t = time.monotonic_ns()
        if self.current.relay is None:
            raise DeviceError("corrupt needs the relay", hint="run with the relay on")
        self.current.relay.stdin.write(f"corrupt {seconds:.6f} {probability:.6f}\n")
        self.current.relay.stdin.flush()
        return t

    def close(self) -> None:
        if self.current is not None:
            self.unplug()

    def __enter__(self) -> "PluggableDevice":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _cont(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGCONT)


def _relay_stats(relay: subprocess.Popen) -> dict:
    """The relay's last JSON line (it exits when the board's pty goes away, or its stdin ends)."""
    try:
        relay.stdin.close()
    except OSError:
        pass
    try:
        relay.wait(5)
    except subprocess.TimeoutExpired:
        relay.kill()
        relay.wait(5)
    lines = [ln for ln in relay.stdout.read().splitlines() if ln.startswith("{")]
    relay.stdout.close()
    return json.loads(lines[-1]) if lines else {}
