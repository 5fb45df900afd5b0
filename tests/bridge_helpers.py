"""Helpers shared by the sync-bridge tests: waiting, driving frames, accounting, the C firmware's host build."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

from conftest import require, require_program

#: SyncClient options for tests of anything but lateness: on a loaded machine a pulse may reach the
#: device more than the default 4 ms late and be refused (LATE); these tests want it emitted
LENIENT = {"max_pulse_delay_ms": 1000.0}

FW_DIR = Path(__file__).resolve().parents[1] / "firmware_bridge" / "firmware"
FW_HOST = FW_DIR / "build" / "vpigeon-fw-host"


def wait_for(cond, timeout_s: float = 5.0) -> bool:
    """Poll ``cond`` until it holds or ``timeout_s`` passes; whether it held (``cond`` runs once per poll)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if cond():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.005)


def run_frames(client, n: int, period_s: float = 1 / 120, first: int = 0, photodiode: bool = False) -> list[int]:
    """Send ``n`` pulses at ``period_s`` like the rig loop; return the present times (ns)."""
    presents = []
    for i in range(first, first + n):
        t = time.monotonic_ns()
        if photodiode:
            client.on_present(i % 2 == 0, t)
            presents.append(t)
        client.send_pulse(i)
        time.sleep(period_s)
    return presents


def accounted(client) -> int:
    """send_pulse calls whose outcome is final: not sent (immediate), ACKed, or missing (later)."""
    c = client.counters()
    not_sent = sum(v for k, v in c.items() if k.startswith("pulses_") and k != "pulses_sent")
    return not_sent + c["acked"] + sum(v for k, v in c.items() if k.startswith("missing_"))


def build_fw_host() -> Path:
    """``make host`` (incremental); skip locally / fail in CI without a C toolchain."""
    require_program("make", "apt-get install -y make")
    require("a C compiler (cc)", shutil.which("cc") is not None or shutil.which("gcc") is not None,
            "apt-get install -y gcc")
    build = subprocess.run(["make", "-C", str(FW_DIR), "host"], capture_output=True, text=True, timeout=120)
    assert build.returncode == 0, build.stdout + build.stderr
    assert FW_HOST.exists()
    return FW_HOST


class FwHost:
    """A running vpigeon-fw-host; ``path`` is its pty, ``edges()`` its sync-pin edge log."""

    def __init__(self, binary: Path, edges: Path, *args: str):
        self.edges_path = edges
        self.proc = subprocess.Popen([str(binary), "--edges", str(edges), *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/"), self.proc.stderr.read()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        return self.proc.wait(5)

    def edges(self) -> list[tuple[int, int]]:
        rows = [line.split(",") for line in self.edges_path.read_text().split()]
        return [(int(t), int(level)) for t, level in rows]
