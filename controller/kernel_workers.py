"""The kernel's worker threads (``kworker/*``) raised to SCHED_FIFO while the rig runs.

Deferred kernel work runs in ``kworker`` threads at ordinary priority: among
it the pty / tty flush that carries each sync pulse to the device, and
per-CPU work the memory manager waits for. On a 2-core machine whose cores
the rig's SCHED_FIFO threads (loop, llvmpipe's rasterisers) keep busy, that
work waits for them: measured on the 2-core VM over 10 minutes
(docs/performance.md, "Rig loop", finding 3), pulse -> device edge 1.74 ms
median / 3.83 ms p99 with the kworkers at SCHED_OTHER and 0.04 / 1.91 ms with
them at SCHED_FIFO 45 (the host build on a pty).

``realtime.kernel_workers_priority = N`` (0, the default, leaves them alone)
puts every kworker at SCHED_FIFO N. Workers come and go (the kernel's pools
start and retire them), so a thread re-applies it once a second; on close the
threads it changed go back to SCHED_OTHER. This is a change to the whole
machine, for a dedicated rig PC; it needs CAP_SYS_NICE (root, or the unit's
``AmbientCapabilities=CAP_SYS_NICE``): without it a warning says so once and
nothing changes.
"""

from __future__ import annotations

import logging
import os
import threading

from controller.realtime import Role, read_proc_stat, step_down

logger = logging.getLogger(__name__)

#: the parent of every kernel thread (kthreadd)
KTHREADD_PID = 2
#: how often newly started workers are raised, s
REAPPLY_INTERVAL_S = 1.0


def kernel_worker_pids(proc: str = "/proc") -> list[int]:
    """PIDs of the kernel's ``kworker/*`` threads (children of kthreadd), in PID order."""
    out = []
    for entry in os.listdir(proc):
        if not entry.isdigit():
            continue
        try:
            comm, fields = read_proc_stat(f"{proc}/{entry}/stat")
        except OSError:
            continue  # it ended
        if int(fields[1]) == KTHREADD_PID and comm.startswith("kworker"):  # field 4: ppid
            out.append(int(entry))
    return sorted(out)


class KernelWorkerBoost:
    """Keep every kworker at SCHED_FIFO ``priority`` while started (``priority`` 0: do nothing).

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority, 1..99 (``realtime.kernel_workers_priority``), or 0 for off.
    """

    def __init__(self, priority: int):
        self.priority = int(priority)
        self.changed: set[int] = set()  # PIDs this object raised (and restores)
        self.refused: str | None = None  # why the OS said no, once
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def apply(self) -> int:
        """Raise the workers not raised yet; the number raised now (0 when off or refused)."""
        if self.priority <= 0 or self.refused is not None:
            return 0
        raised = 0
        param = os.sched_param(self.priority)
        for pid in kernel_worker_pids():
            if pid in self.changed:
                continue
            try:
                if os.sched_getscheduler(pid) != os.SCHED_FIFO:
                    os.sched_setscheduler(pid, os.SCHED_FIFO, param)
                    self.changed.add(pid)
                    raised += 1
            except ProcessLookupError:
                continue  # it ended
            except PermissionError as exc:
                self.refused = str(exc)
                logger.warning("realtime: kernel workers not raised to SCHED_FIFO %d (%s); grant "
                               "CAP_SYS_NICE or set realtime.kernel_workers_priority = 0",
                               self.priority, exc)
                return raised
        return raised

    def restore(self) -> None:
        """The workers this object raised back to SCHED_OTHER (those that still exist)."""
        alive = set(kernel_worker_pids())  # a PID reused by another process is not ours to touch
        for pid in sorted(self.changed & alive):
            try:
                os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass  # it ended meanwhile
        self.changed.clear()

    def start(self) -> "KernelWorkerBoost":
        """Apply now and once every :data:`REAPPLY_INTERVAL_S` in a thread, until :meth:`close`."""
        if self.priority > 0 and self._thread is None:
            self.apply()
            self._thread = threading.Thread(target=self._run, name="vpigeon-kworkers", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        step_down(Role.PYTHON)  # created by the loop thread: not at the loop's priority
        while not self._stop.wait(REAPPLY_INTERVAL_S) and self.refused is None:
            self.apply()

    def close(self) -> None:
        """Stop re-applying and restore the workers."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        self.restore()

    def as_dict(self) -> dict:
        """For the session metadata: the priority, how many workers are raised, any refusal."""
        return {"priority": self.priority, "raised": len(self.changed), "refused": self.refused}
