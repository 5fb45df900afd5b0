"""CPU load beside the rig: N busy-looping processes (``--load N``)."""

from __future__ import annotations

import os
import subprocess
import sys

_BURN = "while True:\n    pass\n"


class CpuBurners:
    """``n`` child processes that each keep one CPU busy (ordinary priority), until :meth:`stop`.

    Use as a context manager; ``n = 0`` starts nothing.
    """

    def __init__(self, n: int):
        self.n = int(n)
        self.procs: list[subprocess.Popen] = []

    def start(self) -> "CpuBurners":
        for _ in range(self.n):
            self.procs.append(subprocess.Popen([sys.executable, "-c", _BURN],
                                               stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL))
        return self

    def stop(self) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        self.procs.clear()

    def __enter__(self) -> "CpuBurners":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def fifo_permitted(priority: int = 50) -> bool | str:
    """Whether this process may use SCHED_FIFO (tried and undone at once); else the refusal."""
    try:
        before = os.sched_getscheduler(0)
        param = os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        os.sched_setscheduler(0, before, param)
        return True
    except (OSError, AttributeError) as exc:
        return f"refused: {exc}"
