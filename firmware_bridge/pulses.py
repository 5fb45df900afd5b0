"""The ledger of pulses written to the device, from write to outcome.

The outcomes are :class:`~firmware_bridge.pulsestatus.PulseStatus` (re-exported
here). :class:`PulseLedger` records the pulses written, in order: a fixed ring of
preallocated C arrays with one producer (the thread that writes PULSEs, under
the link's write lock) and one consumer (the reader thread, which resolves
each pulse from the ACKs -- a device answers in order --, ERROR BUSY /
BAD_ARG, the ACK timeout, link loss and the device's own count of edges in
its HEARTBEATs). Each array has a single writer, so the two threads share no
lock; the GIL orders the stores.
"""

from __future__ import annotations

from array import array
from collections import deque
from typing import NamedTuple

from firmware_bridge.pulsestatus import (
    FATE_UNKNOWN, IMMEDIATE, LATER, ON_THE_WIRE, UNKNOWN_KEPT, MissingPulse, PulseStatus)

#: the outcome table is re-exported: the ledger's vocabulary
__all__ = ["COUNT_MARGIN_US", "FATE_UNKNOWN", "IMMEDIATE", "LATER", "NO_ACK_KEPT", "ON_THE_WIRE", "UNKNOWN_KEPT",
           "EdgeCount", "MissingPulse", "PulseLedger", "PulseStatus"]


_WRITING, _WRITTEN, _FAILED = 0, 1, 2
_U32 = 0xFFFFFFFF
#: NO_ACK pulses of the current connection kept for the HEARTBEAT count (2 s at 120 Hz)
NO_ACK_KEPT = 256
#: a pulse counts as settled before a HEARTBEAT when its deadline is this far before the HEARTBEAT's
#: time (µs): the firmware counts an edge in the same poll as it happens, a few µs before the HEARTBEAT
COUNT_MARGIN_US = 2000


def _signed32(x: int) -> int:
    """``x`` mod 2^32 as a signed 32-bit difference."""
    return ((x & _U32) ^ 0x80000000) - 0x80000000


class EdgeCount(NamedTuple):
    """What a HEARTBEAT's count of edges said about ``frames`` kept NO_ACK pulses (oldest ``first_frame_id``).

    ``fired`` of them produced an edge. ``settled``: each frame was revised
    (all fired: FIRED; none: NO_EDGE); else which ones fired is unknown and they stay NO_ACK.
    """

    first_frame_id: int
    last_frame_id: int
    frames: int
    fired: int
    settled: bool

    def describe(self) -> str:
        """In words, for the event log."""
        what = ("all fired" if self.fired else "none fired") if self.settled else f"{self.fired} fired, which is unknown"
        return (f"{self.frames} pulses without a report (frames {self.first_frame_id}-{self.last_frame_id}): "
                f"{what} (the device's HEARTBEAT count)")


class PulseLedger:
    """Pulses written to the device, from write to ACK (or loss); bounded, allocation-free per pulse.

    Producer side (the writing thread, under the link's write lock):
    :meth:`full`, :meth:`publish` before the write, :meth:`complete` after.
    A pulse is published *before* its bytes go out, so its ACK can never
    arrive first. Consumer side (the reader thread only): :meth:`on_ack`,
    :meth:`on_refused`, :meth:`sweep`, :meth:`resolve_all`. Frames that end
    without an ACK are appended to :attr:`missing` (bounded; the log drains it).

    Parameters
    ----------
    capacity : int
        Unresolved pulses held (power of two); 1024 is 8.5 s at 120 Hz.
    missing_max : int
        Bound of :attr:`missing`; beyond it the oldest record is dropped and
        counted in :attr:`missing_overflow` (the per-status counts stay exact).

    Notes
    -----
    The count (:meth:`count_edges`): firmware 0.3 counts, in HEARTBEAT
    ``pulses``, each edge as it sends that edge's ACK_MASK, so a HEARTBEAT
    comes after the reports of every edge it counts. From the first HEARTBEAT
    of a connection with no pulse in doubt the ledger knows the count's
    offset; at each later one, the count less the offset less the pulses of
    this connection known to be on the wire is the number of edges whose
    reports were lost: among the kept NO_ACK pulses whose deadline was before
    the HEARTBEAT (and the pulses still in doubt at it). None: they are
    NO_EDGE; all: FIRED; some: which is unknown, and the number is reported.
    """

    def __init__(self, capacity: int = 1024, missing_max: int = 2048):
        if capacity & (capacity - 1):
            raise ValueError(f"capacity {capacity} is not a power of two")
        self.capacity = capacity
        self._mask = capacity - 1
        # C arrays: a store keeps the value, not the caller's int object (nothing outlives a call)
        self._frame = array("q", bytes(8 * capacity))  # (capacity,) frame ids
        self._seq = array("B", bytes(capacity))  # (capacity,) PULSE seq bytes
        self._t_ns = array("q", bytes(8 * capacity))  # (capacity,) host ns at write
        self._written = array("B", [_WRITTEN]) * capacity  # (capacity,) producer only: _WRITING/_WRITTEN/_FAILED
        self._resolved = array("q", bytes(8 * capacity))  # (capacity,) consumer only: position + 1 once resolved
        self.published = 0  # producer only: pulses published (absolute position of the next)
        self._head = 0  # consumer only: oldest position not yet resolved
        self.missing: deque[MissingPulse] = deque(maxlen=missing_max)
        self.missing_overflow = 0
        self.counts = [0] * len(PulseStatus)  # later outcomes, by status value
        self.unexpected_acks = 0
        #: (u32 frame id, frame id, status) of pulses resolved by link loss, newest last (consumer side)
        self._unknown: deque[tuple[int, int, PulseStatus]] = deque(maxlen=UNKNOWN_KEPT)
        self.revised = 0
        self._deadline = array("q", bytes(8 * capacity))  # (capacity,) PULSE_BY deadline (device us, u32); -1: none
        # the HEARTBEAT count (consumer side; :meth:`new_connection` resets it)
        self._conn_start = 0  # position of this connection's first pulse
        self._conn_fired = 0  # pulses of this connection resolved ACKED or FIRED
        self._count_offset: int | None = None  # HEARTBEAT pulses - _conn_fired when nothing was in doubt
        self._no_ack: deque[tuple[int, int]] = deque()  # (frame id, deadline) of this connection's NO_ACKs
        self.count_mismatches = 0  # HEARTBEAT counts the ledger could not explain (the offset was relearnt)
        self.edges_unattributed = 0  # edges a HEARTBEAT counted whose frame is unknown (see EdgeCount)

    @property
    def acked(self) -> int:
        return self.counts[PulseStatus.ACKED]

    # --- producer ----------------------------------------------------------------
    def full(self) -> bool:
        return self.published - self._head >= self.capacity

    def publish(self, frame_id: int, seq: int, t_ns: int, deadline_us: int = -1) -> int:
        """Record a pulse about to be written (PULSE_BY: its u32 ``deadline_us``); returns its slot for
        :meth:`complete`."""
        i = self.published & self._mask
        self._frame[i] = frame_id
        self._seq[i] = seq
        self._t_ns[i] = t_ns
        self._deadline[i] = deadline_us
        self._written[i] = _WRITING
        self.published += 1
        return i

    def complete(self, slot: int, ok: bool) -> None:
        """The write of ``slot`` finished; ``ok`` False: nothing usable went out (never resolved)."""
        self._written[slot] = _WRITTEN if ok else _FAILED

    # --- consumer ----------------------------------------------------------------
    def in_flight(self) -> int:
        """Pulses written and not yet resolved (an upper bound; consumer side)."""
        return self.published - self._head

    def _open(self, pos: int) -> bool:
        i = pos & self._mask
        return self._resolved[i] != pos + 1 and self._written[i] != _FAILED

    def _resolve(self, pos: int, status: PulseStatus) -> None:
        i = pos & self._mask
        self._resolved[i] = pos + 1
        self.counts[status] += 1
        if pos >= self._conn_start:
            if status in ON_THE_WIRE:
                self._conn_fired += 1
            elif status is PulseStatus.NO_ACK:
                self._keep_no_ack(self._frame[i], self._deadline[i])
        if status is not PulseStatus.ACKED:
            if len(self.missing) == self.missing.maxlen:
                self.missing_overflow += 1
            self.missing.append(MissingPulse(self._frame[i], status))

    def _advance(self) -> None:
        end = self.published
        while self._head < end and not self._open(self._head):
            self._head += 1

    def find_open(self, frame_id: int) -> int:
        """The position of the open pulse of (u32) ``frame_id``, or -1."""
        pos, end = self._head, self.published
        while pos < end and not (self._open(pos) and self._frame[pos & self._mask] & _U32 == frame_id):
            pos += 1
        return -1 if pos == end else pos

    def match_ack(self, frame_id: int) -> int:
        """The position of the open pulse an ACK for (u32) ``frame_id`` names, or -1 (counted unexpected)."""
        pos = self.find_open(frame_id)
        if pos < 0:
            self.unexpected_acks += 1
        return pos

    def frame_at(self, pos: int) -> int:
        """The full frame id of the pulse at ``pos``."""
        return self._frame[pos & self._mask]

    def resolve_ack(self, pos: int) -> None:
        """The pulse at ``pos`` (from :meth:`match_ack`) is ACKED; the open ones before it are NO_ACK."""
        for p in range(self._head, pos):
            if self._open(p):
                self._resolve(p, PulseStatus.NO_ACK)
        self._resolve(pos, PulseStatus.ACKED)
        self._advance()

    def settle_before(self, pos: int, frame_id: int, fired_before: int, bits: int = 32) -> int:
        """Settle the open pulses before ``pos`` from an ACK_MASK for (u32) ``frame_id``.

        ``pos`` is that frame's open position, or :attr:`published` for an
        ACK_MASK repeated after its frame was resolved (pulses written after
        ``frame_id`` lie outside its bits and are left alone).

        An open pulse ``i + 1`` frame ids before ``frame_id`` (``i < bits``) is
        FIRED when bit i of ``fired_before`` is set, else NO_EDGE; those further
        back stay open (:meth:`resolve_ack` makes them NO_ACK). The pulse named
        by the lowest set bit (the mask's ``prev_t_us`` is its edge time) stays
        open too: returns its position for the caller to ACK, or -1.
        """
        low = (fired_before & -fired_before).bit_length() - 1  # -1: no bit set
        timed, frames = -1, self._frame
        for p in range(self._head, pos):
            if not self._open(p):
                continue
            i = (frame_id - 1 - frames[p & self._mask]) & _U32
            if i >= bits:
                continue
            if i == low:
                timed = p
            else:
                self._resolve(p, PulseStatus.FIRED if fired_before >> i & 1 else PulseStatus.NO_EDGE)
        return timed

    def on_ack(self, frame_id: int) -> int:
        """:meth:`match_ack` then :meth:`resolve_ack`; returns the full frame id, or -1."""
        pos = self.match_ack(frame_id)
        if pos < 0:
            return -1
        self.resolve_ack(pos)
        return self.frame_at(pos)

    def on_refused(self, seq: int, status: PulseStatus) -> bool:
        """The device refused the PULSE with ``seq`` (ERROR BUSY / BAD_ARG): that frame gets ``status``."""
        for pos in range(self._head, self.published):
            if self._open(pos) and self._seq[pos & self._mask] == seq:
                self._resolve(pos, status)
                self._advance()
                return True
        return False

    def sweep(self, now_ns: int, timeout_ns: int) -> None:
        """Open pulses written more than ``timeout_ns`` before ``now_ns`` are NO_ACK."""
        self._advance()
        while self._head < self.published and now_ns - self._t_ns[self._head & self._mask] > timeout_ns:
            if self._open(self._head):
                self._resolve(self._head, PulseStatus.NO_ACK)
            self._head += 1
            self._advance()

    def oldest_open_frame(self) -> int:
        """Frame id of the oldest unresolved pulse, or -1 (consumer side)."""
        for pos in range(self._head, self.published):
            if self._open(pos):
                return self._frame[pos & self._mask]
        return -1

    def resolve_all(self, status: PulseStatus) -> int:
        """Every open pulse gets ``status`` (link lost, client closed); returns how many.

        Call it only while no pulse is being written (the link holds its write lock).
        """
        n = 0
        for pos in range(self._head, self.published):
            if self._open(pos):
                self._resolve(pos, status)
                if status in FATE_UNKNOWN:
                    frame = self._frame[pos & self._mask]
                    self._unknown.append((frame & _U32, frame, status))
                n += 1
        self._head = self.published
        return n

    def revise(self, frame_id: int, status: PulseStatus) -> int:
        """A pulse resolved by link loss turned out ACKED or FIRED: revise it; its frame id, or -1.

        ``frame_id`` is the u32 id a late ACK / ACK_MASK names. A FIRED revision
        is reported again through :attr:`missing`; an ACKED one through the
        caller's ACK record.
        """
        for k, (u32, frame, old) in enumerate(self._unknown):
            if u32 == frame_id:
                del self._unknown[k]
                self._recount(frame, old, status)
                return frame
        return -1

    def revise_fired(self, frame_id: int, fired_before: int, bits: int = 32) -> None:
        """Revise to FIRED every pulse resolved by link loss that an ACK_MASK for ``frame_id`` says fired.

        Runs for every ACK_MASK: it walks the kept pulses newest first and
        stops at the first one older than the mask's ``bits`` frames (those
        before it are older still), so it costs nothing once a link loss is
        more than ``bits`` frames back.
        """
        hits = []  # revised after the walk: revise() changes what is walked
        for u32, _, _ in reversed(self._unknown):
            i = (frame_id - 1 - u32) & _U32
            if i < bits:
                if fired_before >> i & 1:
                    hits.append(u32)
            elif i < 1 << 31:
                break  # older than the window (i >= 2^31: a frame at or after frame_id)
        for u32 in hits:
            self.revise(u32, PulseStatus.FIRED)

    # --- the HEARTBEAT count (consumer side) -------------------------------------
    @property
    def count_offset(self) -> int | None:
        """HEARTBEAT count less this connection's pulses on the wire, once learnt (u32); None before."""
        return self._count_offset

    def new_connection(self) -> None:
        """A connection starts: its count offset is learnt afresh (a device seen again may have rebooted)."""
        self._conn_start, self._conn_fired = self.published, 0
        self._count_offset = None
        self._no_ack.clear()

    def _keep_no_ack(self, frame: int, deadline_us: int) -> None:
        if len(self._no_ack) >= NO_ACK_KEPT:  # one would go uncounted: the offset is no longer known
            self._no_ack.clear()
            self._count_offset = None
        self._no_ack.append((frame, deadline_us))

    def _open_written_before(self, t_ns: int) -> int:
        n = 0
        for pos in range(self._head, self.published):
            if self._open(pos) and self._t_ns[pos & self._mask] < t_ns:
                n += 1
        return n

    def count_edges(self, pulses: int, t_us: int, rx_ns: int) -> EdgeCount | None:
        """A HEARTBEAT (firmware 0.3) said ``pulses`` edges (u32) at device ``t_us``; it arrived at ``rx_ns``.

        Settles the kept NO_ACK pulses whose deadline came :data:`COUNT_MARGIN_US`
        before ``t_us`` from the count (class Notes). Returns what it said of
        them, or None (nothing kept, no offset yet, or still in doubt: pulses
        without a report that may have fired just before the HEARTBEAT).
        """
        due = [(f, d) for f, d in self._no_ack if d >= 0 and _signed32(t_us - COUNT_MARGIN_US - d) > 0]
        doubt = self._open_written_before(rx_ns) + len(self._no_ack) - len(due)
        if self._count_offset is None:
            if not due and not doubt:
                self._count_offset = (pulses - self._conn_fired) & _U32
            return None
        lost = _signed32(pulses - self._count_offset - self._conn_fired)
        if not 0 <= lost <= len(due) + doubt:  # not this connection's count (or a report counted twice)
            self.count_mismatches += 1
            self._count_offset = None
            self._no_ack.clear()
            return None
        if not due or (0 < lost < len(due) + doubt and doubt):
            return None
        settled = lost == 0 or lost == len(due) + doubt
        if settled:
            status = PulseStatus.FIRED if lost else PulseStatus.NO_EDGE
            for frame, _ in due:
                self._revise_no_ack(frame, status)
        else:  # none in doubt: `lost` of the due ones fired, which is unknown; count them once
            self._count_offset = (self._count_offset + lost) & _U32
            self.edges_unattributed += lost
        self._no_ack = deque(k for k in self._no_ack if k not in due)
        return EdgeCount(due[0][0], due[-1][0], len(due), min(lost, len(due)), settled)

    def _revise_no_ack(self, frame: int, status: PulseStatus) -> None:
        """A kept NO_ACK pulse is FIRED or NO_EDGE after all (reported again through :attr:`missing`)."""
        self._recount(frame, PulseStatus.NO_ACK, status)
        if status is PulseStatus.FIRED:
            self._conn_fired += 1

    def _recount(self, frame: int, old: PulseStatus, new: PulseStatus) -> None:
        """A resolved pulse turned out ``new``, not ``old``: the counts follow; all but ACKED are reported
        again through :attr:`missing` (an ACKED one through the caller's ACK record)."""
        self.counts[old] -= 1
        self.counts[new] += 1
        self.revised += 1
        if new is not PulseStatus.ACKED:
            self.missing.append(MissingPulse(frame, new))
