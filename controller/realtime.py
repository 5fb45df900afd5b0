"""The real-time layout: which thread of the rig runs at which scheduling policy and priority.

Threads inherit their creator's policy, and llvmpipe starts its rasteriser
threads when a GL context is created, so the layout is applied on purpose,
by role, to every thread of the process (:func:`apply_layout`) after the parts
are open and after each session starts (its log writer is a new thread), and
the content and tracker processes apply their own roles (:func:`apply_role`). With
``realtime.fifo_priority = P`` > 0 the roles are (:data:`LAYOUT`):

============  ===========================  =========================================
role          threads                      scheduling
============  ===========================  =========================================
loop          the loop (main) thread       SCHED_FIFO P
sync          ``vpigeon-sync-*``           SCHED_FIFO P - 2
log           ``vpigeon-session-log``      SCHED_FIFO P - 4
tracking      the tracker process          SCHED_FIFO P - 6
python        other Python threads         SCHED_FIFO P - 8 (control socket, status)
content_cl    the content process while    SCHED_FIFO P - 9
              in closed-loop mode
render        llvmpipe's ``llvmpipe-N``    SCHED_FIFO P - 10
content       the content process          SCHED_OTHER, nice -10
============  ===========================  =========================================

Why (measured, docs/performance.md "The real-time layout"): a Python thread
preempted while it holds the GIL stalls the loop thread until it runs again,
so every Python thread of the loop process is real-time, above the
rasterisers; the content process is CPU-heavy with plenty of lead, and as
SCHED_FIFO it held a CPU against the kernel's ordinary-priority pty / USB
flush work that carries the pulses (the loop also sleeps ``loop.pulse_yield_us``
right after each pulse, so that work gets the loop's CPU). In closed-loop mode
the content process has only ``tracking.content_lead_us`` (6 ms) to compute a
slot, and as SCHED_OTHER the rasterisers starved it (10 minutes at 200 Hz: 8.8 %
of slots dropped, receive -> present p99 13.3 ms), so while the session is in
closed-loop mode it runs SCHED_FIFO just above the rasterisers
(``Role.CONTENT_CLOSED_LOOP``; the content process switches on each mode change).

``sys.setswitchinterval`` is set too (default 0.5 ms): a lower-priority
Python thread holding the GIL is asked to drop it after that long, instead of
CPython's 5 ms. Every setting the OS refuses (EPERM without CAP_SYS_NICE /
rtprio, RT group scheduling on, RLIMIT_MEMLOCK, ...) is logged as a warning
and skipped; :class:`RealtimeReport` says what took effect (session metadata).

Garbage collection: start-up objects are moved to the permanent generation
with ``gc.freeze()`` and the cyclic collector is disabled while a session
runs; :func:`controlled_collect` runs a young-generation collection at a
moment the loop chooses (between sessions, or when idle).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import enum
import fnmatch
import gc
import logging
import os
import sys
import threading

logger = logging.getLogger(__name__)

_MCL_CURRENT, _MCL_FUTURE = 1, 2


class Role(enum.Enum):
    """A thread's (or process's) job in the rig; :data:`LAYOUT` gives each its scheduling."""

    LOOP = "loop"
    SYNC = "sync"
    LOG = "log"
    TRACKING = "tracking"
    PYTHON = "python"  # any other Python thread of the loop process (control socket, status)
    RENDER = "render"  # llvmpipe's rasteriser threads (native)
    CONTENT = "content"  # the content process
    CONTENT_CLOSED_LOOP = "content_closedloop"  # the content process while in closed-loop mode
    OTHER = "other"  # native threads of unknown job: left alone


@dataclasses.dataclass(frozen=True)
class Policy:
    """SCHED_FIFO at the loop's priority + ``fifo_offset``, or (``fifo_offset`` None) SCHED_OTHER at ``nice``."""

    fifo_offset: int | None
    nice: int = 0


#: The layout (the loop at priority P), measured on the 2-core VM (docs/performance.md, "The
#: real-time layout"). Every *Python* thread of the loop process runs SCHED_FIFO above the
#: rasterisers, so none is ever preempted while it holds the GIL the loop thread needs next;
#: the rasterisers stay SCHED_FIFO (as SCHED_OTHER, even at nice -10, frames were not finished in
#: time under load); the content process, CPU-heavy but with ~130 ms of lead, runs SCHED_OTHER at
#: nice -10, so it does not hold a CPU against the kernel's own I/O work (the pty / USB-serial
#: flush that carries the pulses runs in an ordinary-priority kworker). In closed-loop mode the
#: content process has a 6 ms lead, not ~130 ms: it runs SCHED_FIFO just above the rasterisers.
LAYOUT = {Role.LOOP: Policy(0), Role.SYNC: Policy(-2), Role.LOG: Policy(-4), Role.TRACKING: Policy(-6),
          Role.PYTHON: Policy(-8), Role.CONTENT_CLOSED_LOOP: Policy(-9), Role.RENDER: Policy(-10),
          Role.CONTENT: Policy(None, -10)}

#: (thread-name pattern, role): Python thread names, or the kernel's comm for native threads
THREAD_ROLES = (("MainThread", Role.LOOP), ("vpigeon-loop", Role.LOOP), ("llvmpipe-*", Role.RENDER),
                ("vpigeon-sync*", Role.SYNC), ("vpigeon-session-log", Role.LOG))


def role_priority(role: Role, loop_priority: int) -> int:
    """SCHED_FIFO priority of ``role`` when the loop runs at ``loop_priority`` (0: SCHED_OTHER)."""
    policy = LAYOUT.get(role)
    if loop_priority <= 0 or policy is None or policy.fifo_offset is None:
        return 0
    return max(1, loop_priority + policy.fifo_offset)


def role_nice(role: Role, loop_priority: int) -> int:
    """Nice value of ``role`` under SCHED_OTHER when the layout is on (0 otherwise)."""
    policy = LAYOUT.get(role)
    return policy.nice if loop_priority > 0 and policy is not None and policy.fifo_offset is None else 0


def role_of(name: str, python: bool = False) -> Role:
    """The role of a thread called ``name`` (:data:`THREAD_ROLES`); another Python thread is PYTHON."""
    for pattern, role in THREAD_ROLES:
        if fnmatch.fnmatchcase(name, pattern):
            return role
    return Role.PYTHON if python else Role.OTHER


def set_thread_policy(tid: int, priority: int, nice: int = 0) -> None:
    """SCHED_FIFO ``priority`` (> 0), or SCHED_OTHER at ``nice``, for thread ``tid`` (0 = the caller)."""
    if priority > 0:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    else:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, tid, nice)  # Linux: a thread id sets that thread's nice


def _apply(tid: int, role: Role, loop_priority: int) -> None:
    set_thread_policy(tid, role_priority(role, loop_priority), role_nice(role, loop_priority))


def read_proc_stat(path: str) -> tuple[str, list[str]]:
    """``(comm, fields)`` of a ``/proc/.../stat`` file: ``fields[0]`` is proc(5)'s field 3 (state),
    so field N is ``fields[N - 3]``; comm may hold spaces and parentheses. Raises OSError."""
    with open(path) as fh:
        stat = fh.read()
    return stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2:].split()


def thread_table() -> list[dict]:
    """Every thread of this process: ``tid``, kernel ``comm``, Python ``name``, ``policy``, ``priority``.

    Read from ``/proc/self/task/*/stat`` (fields 40 rt_priority and 41 policy).
    """
    names = {t.native_id: t.name for t in threading.enumerate()}
    out = []
    for entry in sorted(os.listdir("/proc/self/task"), key=int):
        try:
            comm, fields = read_proc_stat(f"/proc/self/task/{entry}/stat")
        except OSError:
            continue  # the thread ended
        tid = int(entry)
        out.append({"tid": tid, "comm": comm, "name": names.get(tid, comm), "python": tid in names,
                    "priority": int(fields[37]), "policy": int(fields[38]), "nice": int(fields[16])})
    return out


@dataclasses.dataclass
class RealtimeReport:
    """What :func:`enter_realtime` / :func:`apply_layout` applied (each a bool or the refusal reason)."""

    gc_frozen: bool = False
    sched_fifo: bool | str = False
    affinity: bool | str = False
    mlockall: bool | str = False
    switch_interval_s: float = 0.0
    previous_switch_interval_s: float = 0.0
    previous_affinity: tuple = ()
    threads: list = dataclasses.field(default_factory=list)
    kernel_workers: dict = dataclasses.field(default_factory=dict)  # KernelWorkerBoost.as_dict()

    def as_dict(self) -> dict:
        if getattr(self, "boost", None) is not None:
            self.kernel_workers = self.boost.as_dict()
        return dataclasses.asdict(self)


def _try(what: str, fn) -> bool | str:
    try:
        fn()
        return True
    except (OSError, AttributeError, ValueError) as exc:
        logger.warning("realtime: %s not applied (%s); continuing without it", what, exc)
        return f"refused: {exc}"


def apply_layout(loop_priority: int, loop_tid: int | None = None) -> list[dict]:
    """Give every thread of the process its role's policy (see the module table).

    ``loop_tid`` is the loop thread's native id (default: the calling thread).
    Returns the resulting :func:`thread_table` rows with their ``role``.
    """
    loop_tid = threading.get_native_id() if loop_tid is None else loop_tid
    refused = []
    for row in thread_table():
        role = _role_in(row, loop_tid)
        _name_thread(row)
        if role is Role.OTHER and row["policy"] not in (os.SCHED_FIFO, os.SCHED_RR):
            continue  # not ours to change (e.g. Mesa's SCHED_BATCH disk-cache thread)
        try:
            _apply(row["tid"], role, loop_priority)
        except OSError as exc:
            refused.append(f"{row['name']}: {exc}")
    if refused:
        logger.warning("realtime: scheduling not applied to %s; continuing without it", "; ".join(refused))
    rows = thread_table()
    for row in rows:
        row["role"] = _role_in(row, loop_tid).name.lower()
    return rows


def _role_in(row: dict, loop_tid: int) -> Role:
    if row["tid"] == loop_tid:
        return Role.LOOP
    role = role_of(row["name"], row["python"])
    return Role.PYTHON if role is Role.LOOP else role  # the main thread when the loop runs elsewhere


def _name_thread(row: dict) -> None:
    """Show a Python thread's name in the kernel's comm (``ps -L``, /proc), 15 bytes at most."""
    name = row["name"][:15]
    if name != row["comm"] and row["name"] != row["comm"]:
        try:
            with open(f"/proc/self/task/{row['tid']}/comm", "w") as fh:
                fh.write(name)
        except OSError:
            pass


def step_down(role: Role) -> None:
    """Called first in a thread the loop starts: from the inherited loop priority to ``role``'s."""
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            _apply(0, role, os.sched_getparam(0).sched_priority)
    except OSError as exc:
        logger.warning("realtime: cannot lower the %s thread (%s)", role.name.lower(), exc)


def apply_role(role: str, loop_priority: int, cpus=None) -> bool | str:
    """Apply ``role``'s policy to the calling thread (the content process uses it at start)."""
    result = _try(f"the {role} layout", lambda: _apply(0, Role(role), loop_priority))
    if cpus:
        _try(f"CPU affinity {cpus} for {role}", lambda: os.sched_setaffinity(0, set(cpus)))
    return result


def _mlockall() -> None:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def enter_realtime(fifo_priority: int = 0, cpu: int = -1, lock_memory: bool = False,
                   freeze_gc: bool = True, switch_interval_us: int = 500,
                   kernel_workers_priority: int = 0) -> RealtimeReport:
    """Apply the real-time layout to the process, the calling thread being the loop.

    Parameters
    ----------
    fifo_priority : int
        SCHED_FIFO priority 1-99 of the loop thread (the other roles get less);
        0 leaves the scheduler alone.
    cpu : int
        CPU to pin the loop thread to; -1 leaves the affinity alone.
    lock_memory : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``.
    freeze_gc : bool
        ``gc.freeze()`` then ``gc.disable()``.
    switch_interval_us : int
        ``sys.setswitchinterval`` (µs); 0 leaves it alone.
    kernel_workers_priority : int
        SCHED_FIFO priority of the kernel's ``kworker`` threads while the rig runs
        (:mod:`controller.kernel_workers`); 0 leaves them alone.
    """
    report = RealtimeReport(previous_switch_interval_s=sys.getswitchinterval())
    if fifo_priority <= 0 and os.sched_getscheduler(0) == os.SCHED_FIFO:
        # started under SCHED_FIFO (chrt, a unit's CPUSchedulingPolicy): keep that priority for
        # the loop, but give every other thread its role rather than the inherited priority
        fifo_priority = os.sched_getparam(0).sched_priority
        logger.warning("realtime: started under SCHED_FIFO %d with realtime.fifo_priority = 0; "
                       "applying the layout with the loop at %d", fifo_priority, fifo_priority)
    if switch_interval_us > 0:
        sys.setswitchinterval(switch_interval_us * 1e-6)
    report.switch_interval_s = sys.getswitchinterval()
    if freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        report.gc_frozen = True
    if fifo_priority > 0:
        report.sched_fifo = _try("SCHED_FIFO", lambda: set_thread_policy(0, fifo_priority))
        if report.sched_fifo is True:
            report.threads = apply_layout(fifo_priority)
    if cpu >= 0:
        report.previous_affinity = tuple(sorted(os.sched_getaffinity(0)))
        report.affinity = _try(f"CPU affinity {cpu}", lambda: os.sched_setaffinity(0, {cpu}))
    if lock_memory:
        report.mlockall = _try("mlockall", _mlockall)
    if kernel_workers_priority > 0:
        from controller.kernel_workers import KernelWorkerBoost
        report.boost = KernelWorkerBoost(kernel_workers_priority).start()
    return report


def controlled_collect() -> int:
    """Collect the youngest generation now (the loop calls this when it is idle)."""
    return gc.collect(0)


def leave_realtime(report: RealtimeReport) -> None:
    """Undo what :func:`enter_realtime` applied (GC, scheduling, affinity, memory lock)."""
    if report.gc_frozen:
        gc.unfreeze()
        gc.enable()
    if report.previous_switch_interval_s:
        sys.setswitchinterval(report.previous_switch_interval_s)
    if report.sched_fifo is True:
        apply_layout(0)
    if report.affinity is True and report.previous_affinity:
        _try("CPU affinity", lambda: os.sched_setaffinity(0, set(report.previous_affinity)))
    if report.mlockall is True:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.munlockall()
    if getattr(report, "boost", None) is not None:
        report.kernel_workers = report.boost.as_dict()  # what was raised, for the report after
        report.boost.close()
        report.boost = None
