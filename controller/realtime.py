"""Real-time settings for the loop thread, each applied where permitted.

Every setting that the OS refuses (EPERM without CAP_SYS_NICE/rtprio,
RLIMIT_MEMLOCK too small, RT group scheduling on, ...) is logged as a
warning and skipped; the loop then runs with ordinary scheduling. The
returned :class:`RealtimeReport` says what took effect (it goes into the
session metadata).

Garbage collection: start-up objects are moved to the permanent generation
with ``gc.freeze()`` and the cyclic collector is disabled while a session
runs; :func:`controlled_collect` runs a young-generation collection at a
moment the loop chooses (between sessions, or when idle).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import gc
import logging
import os

logger = logging.getLogger(__name__)

_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclasses.dataclass
class RealtimeReport:
    """What :func:`enter_realtime` applied (each a bool or the refusal reason)."""

    gc_frozen: bool = False
    sched_fifo: bool | str = False
    affinity: bool | str = False
    mlockall: bool | str = False
    previous_affinity: tuple = ()

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _try(what: str, fn) -> bool | str:
    try:
        fn()
        return True
    except (OSError, AttributeError, ValueError) as exc:
        logger.warning("realtime: %s not applied (%s); continuing without it", what, exc)
        return f"refused: {exc}"


def _mlockall() -> None:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def enter_realtime(fifo_priority: int = 0, cpu: int = -1, lock_memory: bool = False,
                   freeze_gc: bool = True) -> RealtimeReport:
    """Apply the real-time settings to the calling thread/process.

    Parameters
    ----------
    fifo_priority : int
        SCHED_FIFO priority 1-99; 0 leaves the scheduler alone.
    cpu : int
        CPU to pin the process to; -1 leaves the affinity alone.
    lock_memory : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``.
    freeze_gc : bool
        ``gc.freeze()`` then ``gc.disable()``.
    """
    report = RealtimeReport()
    if freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        report.gc_frozen = True
    if fifo_priority > 0:
        report.sched_fifo = _try("SCHED_FIFO", lambda: os.sched_setscheduler(
            0, os.SCHED_FIFO, os.sched_param(fifo_priority)))
    if cpu >= 0:
        report.previous_affinity = tuple(sorted(os.sched_getaffinity(0)))
        report.affinity = _try(f"CPU affinity {cpu}", lambda: os.sched_setaffinity(0, {cpu}))
    if lock_memory:
        report.mlockall = _try("mlockall", _mlockall)
    return report


def controlled_collect() -> int:
    """Collect the youngest generation now (the loop calls this when it is idle)."""
    return gc.collect(0)


def leave_realtime(report: RealtimeReport) -> None:
    """Undo what :func:`enter_realtime` applied (GC, SCHED_FIFO, affinity, memory lock)."""
    if report.gc_frozen:
        gc.unfreeze()
        gc.enable()
    if report.sched_fifo is True:
        _try("SCHED_OTHER", lambda: os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0)))
    if report.affinity is True and report.previous_affinity:
        _try("CPU affinity", lambda: os.sched_setaffinity(0, set(report.previous_affinity)))
    if report.mlockall is True:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.munlockall()
