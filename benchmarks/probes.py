"""Measurement probes around the real rig loop (no copy of it).

The rig loop (:class:`controller.loop.RigLoop`) already timestamps each slot
(scheduled, started, pose ready, render done, presented, pulse) into its
record ring and the session log. Three figures are not in those records; the
probes add them without touching the loop:

- :class:`TimedModel` wraps the runtime model and adds up the wall time of
  ``step_generate`` / ``step_fillin`` per slot (the *model step*; the rest of
  ``pose_ready - started`` is the *post-process*: integrator, arena,
  interpolation);
- :class:`TimedRing` is a :class:`controller.records.FrameRing` that, per
  slot, stores the model time, the *log enqueue* time (``slot()`` to
  ``commit()``: filling the record) and the loop thread's CPU time since the
  previous slot (``time.thread_time_ns``, spin-wait included);
- :class:`MemorySampler` reads the RSS of this process (plus the content
  process's, given its pid) from ``/proc/*/statm`` twice a second on its own
  thread; optionally (``--tracemalloc``: it slows
  every allocation, so it is off by default) it snapshots ``tracemalloc``
  after the warm-up and at the end and reports the lines that grew.

All per-slot arrays are allocated at start-up; the probes add two clock reads
and three array stores per slot.
"""

from __future__ import annotations

import os
import threading
import time
import tracemalloc

import numpy as np

from controller.records import FrameRing

_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE")


class TimedModel:
    """A runtime model whose step calls are timed (everything else is delegated).

    Parameters
    ----------
    model : RuntimeModel
        The real model (``reset``, ``step_generate``, ``step_fillin``, ``fps``, ``order``).
    """

    def __init__(self, model):
        self._model = model
        self.pending_ns = 0  # model time of the slot in progress (ns)

    def __getattr__(self, name):
        return getattr(self._model, name)

    def step_generate(self, out: np.ndarray) -> None:
        t0 = time.monotonic_ns()
        self._model.step_generate(out)
        self.pending_ns += time.monotonic_ns() - t0

    def step_fillin(self, partial: np.ndarray, known: np.ndarray, out: np.ndarray) -> None:
        t0 = time.monotonic_ns()
        self._model.step_fillin(partial, known, out)
        self.pending_ns += time.monotonic_ns() - t0

    def take_ns(self) -> int:
        """Model ns accumulated since the last call (and reset it)."""
        ns, self.pending_ns = self.pending_ns, 0
        return ns


class TimedRing(FrameRing):
    """Record ring that also stores per-slot probe values.

    Parameters
    ----------
    capacity : int
        Ring records (as ``loop.ring_records``).
    n_slots : int
        Slots the run will have (the size of the probe arrays).
    model : TimedModel
        Its ``take_ns()`` is read once per slot.

    Attributes
    ----------
    model_ns, log_ns, cpu_ns : ndarray (n_slots,) int64
        Per slot (index = frame id): model step wall time, record fill time
        (``slot()`` -> ``commit()``), loop-thread CPU time since the previous slot.
    """

    def __init__(self, capacity: int, n_slots: int, model: TimedModel):
        super().__init__(capacity)
        self.model_ns = np.zeros(n_slots, np.int64)
        self.log_ns = np.zeros(n_slots, np.int64)
        self.cpu_ns = np.zeros(n_slots, np.int64)
        self._probe_model = model
        self._slot_t0 = 0
        self._last_cpu = time.thread_time_ns()

    @classmethod
    def replacing(cls, ring: FrameRing, n_slots: int, model: TimedModel) -> "TimedRing":
        """A fresh timed ring of the same capacity as ``ring`` (which must be unused)."""
        if ring.written:
            raise ValueError("the ring to replace has records already")
        return cls(ring.capacity, n_slots, model)

    def slot(self) -> int:
        t0 = time.monotonic_ns()
        k = self.written
        if k < len(self.model_ns):
            self.model_ns[k] = self._probe_model.take_ns()
            cpu = time.thread_time_ns()
            self.cpu_ns[k] = cpu - self._last_cpu
            self._last_cpu = cpu
        self._slot_t0 = t0
        return super().slot()

    def commit(self) -> None:
        k = self.written
        if k < len(self.log_ns):
            self.log_ns[k] = time.monotonic_ns() - self._slot_t0
        super().commit()


class MemorySampler:
    """RSS of this process (and of ``pids``) every ``interval_s`` seconds, on a daemon thread.

    Parameters
    ----------
    max_samples : int
        Capacity of the preallocated sample arrays.
    interval_s : float
    pids : list of int
        Other processes whose RSS is added (the content process).

    Attributes
    ----------
    t_ns, rss_bytes : ndarray (max_samples,) int64
        Sample times (monotonic ns) and RSS; ``n`` samples are valid.
    """

    def __init__(self, max_samples: int, interval_s: float = 0.5, trace_after_s: float | None = None,
                 pids: list | None = None):
        self.trace_after_s = trace_after_s
        self._warm_snapshot = None
        self._warm_traced = 0
        self.t_ns = np.zeros(max_samples, np.int64)
        self.rss_bytes = np.zeros(max_samples, np.int64)
        self.n = 0
        self.interval_s = float(interval_s)
        self._stop = threading.Event()
        self._fd = os.open("/proc/self/statm", os.O_RDONLY)
        self._other_fds = [os.open(f"/proc/{pid}/statm", os.O_RDONLY) for pid in pids or ()]
        self._thread = threading.Thread(target=self._run, name="bench-rss", daemon=True)

    def start(self) -> "MemorySampler":
        """Start sampling (and ``tracemalloc``, when ``trace_after_s`` is set)."""
        if self.trace_after_s is not None:
            tracemalloc.start()
        self.sample()
        self._thread.start()
        return self

    def sample(self) -> None:
        if self.n < len(self.t_ns):
            self.t_ns[self.n] = time.monotonic_ns()
            self.rss_bytes[self.n] = current_rss_bytes(self._fd) + sum(
                _rss_or_zero(fd) for fd in self._other_fds)
            self.n += 1

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.sample()
            if (self.trace_after_s is not None and self._warm_snapshot is None
                    and self.t_ns[self.n - 1] - self.t_ns[0] >= self.trace_after_s * 1e9):
                self._warm_traced = tracemalloc.get_traced_memory()[0]
                self._warm_snapshot = tracemalloc.take_snapshot()

    def traced_growth(self, top: int = 5) -> dict | None:
        """tracemalloc: traced bytes after warm-up vs now, and the lines that grew most (after :meth:`stop`)."""
        if self.trace_after_s is None or self._warm_snapshot is None:
            return None
        end = tracemalloc.take_snapshot()
        now = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        diff = end.compare_to(self._warm_snapshot, "lineno")[:top]
        return {"traced_after_warmup_bytes": int(self._warm_traced), "traced_end_bytes": int(now),
                "growth_bytes": int(now - self._warm_traced),
                "top": [{"where": str(d.traceback[0]), "size_diff_bytes": int(d.size_diff),
                         "count_diff": int(d.count_diff)} for d in diff]}

    def stop(self) -> tuple[np.ndarray, np.ndarray]:
        """Stop, take a last sample; returns ``(t_ns (n,), rss_bytes (n,))``."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sample()
        for fd in (self._fd, *self._other_fds):
            os.close(fd)
        return self.t_ns[:self.n].copy(), self.rss_bytes[:self.n].copy()


def current_rss_bytes(fd: int | None = None) -> int:
    """Resident set size of this process (bytes), from ``/proc/self/statm``."""
    if fd is None:
        with open("/proc/self/statm", "rb") as fh:
            data = fh.read()
    else:
        data = os.pread(fd, 128, 0)
    return int(data.split()[1]) * _PAGE_BYTES


def _rss_or_zero(fd: int) -> int:
    try:
        return current_rss_bytes(fd)
    except (OSError, ValueError, IndexError):  # the other process has ended
        return 0


def peak_rss_bytes() -> int:
    """Peak RSS of this process so far (``ru_maxrss``, bytes)."""
    import resource
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024
