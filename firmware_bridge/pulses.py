"""The pulse queue between the 120 Hz loop and the writer thread, and ACK gap tracking.

:class:`PulseRing` is a fixed-size ring of ``(frame_id, enqueue_ns)`` in
preallocated lists: ``push`` never allocates a container, never blocks
on I/O, and when the ring is full drops the *oldest* entry and returns its
frame id so the caller can record the gap. :class:`AckTracker` remembers the
pulses written to the device and decides, from the ACKs (which a device sends
in order), BUSY errors, timeouts and disconnects, exactly which frame ids got
no pulse.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import NamedTuple

#: reasons a frame got no (acknowledged) pulse
QUEUE_OVERFLOW, STALE, DISCONNECTED, NO_ACK, BUSY, REJECTED, CLOSED = (
    "queue_overflow", "stale", "disconnected", "no_ack", "busy", "rejected", "closed")
REASONS = (QUEUE_OVERFLOW, STALE, DISCONNECTED, NO_ACK, BUSY, REJECTED, CLOSED)


class MissingPulse(NamedTuple):
    """A frame the loop asked a pulse for that has no ACK; ``reason`` is one of :data:`REASONS`."""

    frame_id: int
    reason: str


class PulseRing:
    """Bounded FIFO of pulse requests; full -> the oldest is dropped.

    Storage is two preallocated Python lists (cheaper per item than numpy
    scalars on this path); ``push`` allocates no container.

    Parameters
    ----------
    capacity : int
        Entries held; at 120 Hz, 64 is half a second of backlog.
    """

    def __init__(self, capacity: int = 64):
        self.capacity = capacity
        self._frame = [0] * capacity  # (capacity,) frame ids
        self._t_ns = [0] * capacity  # (capacity,) host ns at enqueue
        self._head = 0  # index of the oldest entry
        self._count = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return self._count

    def push(self, frame_id: int, t_ns: int) -> int:
        """Append; return the frame id dropped to make room, or -1."""
        with self._lock:
            dropped = -1
            cap = self.capacity
            if self._count == cap:
                dropped = self._frame[self._head]
                self._head = (self._head + 1) % cap
                self._count -= 1
            i = (self._head + self._count) % cap
            self._frame[i] = frame_id
            self._t_ns[i] = t_ns
            self._count += 1
            return dropped

    def pop(self) -> tuple[int, int] | None:
        """Remove and return the oldest ``(frame_id, enqueue_ns)``, or None when empty."""
        with self._lock:
            if not self._count:
                return None
            i = self._head
            self._head = (i + 1) % self.capacity
            self._count -= 1
            return self._frame[i], self._t_ns[i]

    def drop_older_than(self, t_ns: int) -> list[int]:
        """Remove the entries enqueued before ``t_ns``; return their frame ids (oldest first)."""
        out = []
        with self._lock:
            while self._count and self._t_ns[self._head] < t_ns:
                out.append(self._frame[self._head])
                self._head = (self._head + 1) % self.capacity
                self._count -= 1
        return out

    def pop_all(self) -> list[int]:
        """Remove everything; return the frame ids (oldest first)."""
        out = []
        while (item := self.pop()) is not None:
            out.append(item[0])
        return out


class Doorbell:
    """A cheap wake-up from the loop thread to the writer thread.

    ``ring`` costs one lock release (no Condition, no allocation); ``wait``
    blocks until the next ring or the timeout. Rings before a wait are merged.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()

    def ring(self) -> None:
        if self._lock.locked():  # armed: wake the waiter (or the next wait returns at once)
            try:
                self._lock.release()
            except RuntimeError:
                pass  # another thread rang it in between

    def wait(self, timeout_s: float) -> bool:
        """True when rung (and re-armed), False on timeout."""
        return self._lock.acquire(timeout=max(timeout_s, 0.0))


class _Pending(NamedTuple):
    seq: int
    frame_id: int
    sent_ns: int


class AckTracker:
    """Pulses written but not yet acknowledged; resolves each to ACKed or missing.

    Parameters
    ----------
    ack_timeout_ns : int
        A pulse with no ACK after this long is missing (``no_ack``).
    max_pending : int
        Bound on remembered pulses (oldest beyond it are declared ``no_ack``).
    """

    def __init__(self, ack_timeout_ns: int = 500_000_000, max_pending: int = 4096):
        self.ack_timeout_ns = ack_timeout_ns
        self.max_pending = max_pending
        self._pending: deque[_Pending] = deque()
        self._lock = threading.Lock()  # guards _pending
        self._count_lock = threading.Lock()  # guards missing + counts (loop and reader threads)
        self.missing: deque[MissingPulse] = deque(maxlen=100_000)
        self.counts = dict.fromkeys(REASONS, 0)
        self.acked = 0
        self.unexpected_acks = 0

    def __len__(self) -> int:
        return len(self._pending)

    def record_missing(self, frame_id: int, reason: str) -> None:
        """Record that ``frame_id`` got no pulse (any thread; also called with ``_lock`` held)."""
        with self._count_lock:
            self.missing.append(MissingPulse(frame_id, reason))
            self.counts[reason] += 1

    def sent(self, seq: int, frame_id: int, sent_ns: int) -> None:
        with self._lock:
            self._pending.append(_Pending(seq, frame_id, sent_ns))
            while len(self._pending) > self.max_pending:
                self.record_missing(self._pending.popleft().frame_id, NO_ACK)

    def on_ack(self, frame_id: int) -> bool:
        """An ACK for ``frame_id``; earlier unacknowledged pulses are missing. False if unknown."""
        with self._lock:
            for i, p in enumerate(self._pending):
                if p.frame_id == frame_id:
                    break
            else:
                self.unexpected_acks += 1
                return False
            for _ in range(i):
                self.record_missing(self._pending.popleft().frame_id, NO_ACK)
            self._pending.popleft()
            self.acked += 1
            return True

    def on_refused(self, ref_seq: int, reason: str) -> bool:
        """The device refused the message ``ref_seq`` (ERROR BUSY / BAD_ARG)."""
        with self._lock:
            for p in self._pending:
                if p.seq == ref_seq:
                    self._pending.remove(p)
                    self.record_missing(p.frame_id, reason)
                    return True
            return False

    def sweep(self, now_ns: int) -> None:
        """Declare pulses older than the ACK timeout missing."""
        with self._lock:
            while self._pending and now_ns - self._pending[0].sent_ns > self.ack_timeout_ns:
                self.record_missing(self._pending.popleft().frame_id, NO_ACK)

    def disconnect(self) -> None:
        """The link went down: every pending pulse is missing (``disconnected``)."""
        with self._lock:
            while self._pending:
                self.record_missing(self._pending.popleft().frame_id, DISCONNECTED)
