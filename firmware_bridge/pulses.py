"""Per-frame pulse outcomes, and the ledger of pulses written to the device.

:class:`PulseStatus` is the one table of what happened to a frame's sync
pulse. :meth:`SyncClient.send_pulse` returns an *immediate* code (the loop
stores it in a uint8 column of the frame row); a pulse that went out
(``SENT``) is resolved *later* by the reader thread to an ACK
(:meth:`SyncClient.drain_acks`) or to one of the later codes, reported per
frame id by :meth:`SyncClient.drain_missing`. ``status.name.lower()`` is the
name used in logs and docs.

:class:`PulseLedger` records the pulses written, in order: a fixed ring of
preallocated C arrays with one producer (the thread that writes PULSEs, under
the link's write lock) and one consumer (the reader thread, which resolves
each pulse from the ACKs -- a device answers in order --, ERROR BUSY /
BAD_ARG, the ACK timeout and link loss). Each array has a single writer, so
the two threads share no lock; the GIL orders the stores.
"""

from __future__ import annotations

from array import array
from collections import deque
from enum import IntEnum
from typing import NamedTuple


class PulseStatus(IntEnum):
    """What happened to one frame's sync pulse (fits a uint8 column)."""

    #: no pulse was asked for this frame (e.g. a dropped slot); for the loop's own use
    NONE = 0
    #: immediate: the whole PULSE frame was written to the port now
    SENT = 1
    #: immediate: no device has connected since ``open()``
    NO_DEVICE = 2
    #: immediate: the link is down (reconnecting); later: it went down before the ACK
    DISCONNECTED = 3
    #: immediate: the OS write buffer was full (nothing, or a torn frame the device discards, went out)
    WOULD_BLOCK = 4
    #: immediate: another thread was writing to the port at that instant (never waited for)
    CONTENDED = 5
    #: immediate: the ledger holds ``capacity`` unresolved pulses (the reader thread is not keeping up)
    QUEUE_FULL = 6
    #: immediate: the client is closed; later: it closed before the ACK arrived
    CLOSED = 7
    #: later: the device acknowledged the pulse (reported through ``drain_acks``)
    ACKED = 8
    #: later: no ACK within the ACK timeout, or a later frame's ACK came first
    NO_ACK = 9
    #: later: the firmware answered ERROR BUSY (its pulse queue was full)
    BUSY = 10
    #: later: the firmware answered ERROR BAD_ARG
    REJECTED = 11
    #: later: the firmware refused it (ERROR LATE): its edge could not start by the deadline, so it never will
    LATE = 12
    #: later: the device went silent (liveness timeout) before the ACK
    LINK_TIMEOUT = 13
    #: later: the device rebooted before the ACK (or refused it as not configured)
    REBOOTED = 14
    #: later: its ACK was lost, but a later ACK_MASK (firmware 0.3) says the device produced its edge (time unknown)
    FIRED = 15
    #: later: a later ACK_MASK says the device produced no edge for it (the PULSE was lost on its way in,
    #: or refused and the refusal lost)
    NO_EDGE = 16


#: codes :meth:`SyncClient.send_pulse` returns
IMMEDIATE = frozenset({PulseStatus.SENT, PulseStatus.NO_DEVICE, PulseStatus.DISCONNECTED, PulseStatus.WOULD_BLOCK,
                       PulseStatus.CONTENDED, PulseStatus.QUEUE_FULL, PulseStatus.CLOSED})
#: codes a SENT pulse resolves to (all but ACKED come out of ``drain_missing``)
LATER = frozenset({PulseStatus.ACKED, PulseStatus.NO_ACK, PulseStatus.BUSY, PulseStatus.REJECTED, PulseStatus.LATE,
                   PulseStatus.LINK_TIMEOUT, PulseStatus.REBOOTED, PulseStatus.DISCONNECTED, PulseStatus.CLOSED,
                   PulseStatus.FIRED, PulseStatus.NO_EDGE})
#: later codes of a pulse whose edge the device produced
ON_THE_WIRE = frozenset({PulseStatus.ACKED, PulseStatus.FIRED})
#: later codes of a pulse in flight when the link went down: it may have fired (a device that comes
#: back without a reboot may still say so, and the frame is revised to ACKED or FIRED)
FATE_UNKNOWN = frozenset({PulseStatus.LINK_TIMEOUT, PulseStatus.DISCONNECTED})
#: link-loss resolutions kept for revision (2 s at 120 Hz)
UNKNOWN_KEPT = 256


class MissingPulse(NamedTuple):
    """A frame whose SENT pulse was not acknowledged, and why (a later :class:`PulseStatus`)."""

    frame_id: int
    status: PulseStatus

    @property
    def reason(self) -> str:
        """The status name for logs (``"no_ack"``, ``"busy"``, ...)."""
        return self.status.name.lower()


_WRITING, _WRITTEN, _FAILED = 0, 1, 2
_U32 = 0xFFFFFFFF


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

    @property
    def acked(self) -> int:
        return self.counts[PulseStatus.ACKED]

    # --- producer ----------------------------------------------------------------
    def full(self) -> bool:
        return self.published - self._head >= self.capacity

    def publish(self, frame_id: int, seq: int, t_ns: int) -> int:
        """Record a pulse about to be written; returns its slot for :meth:`complete`."""
        i = self.published & self._mask
        self._frame[i] = frame_id
        self._seq[i] = seq
        self._t_ns[i] = t_ns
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
                self.counts[old] -= 1
                self.counts[status] += 1
                self.revised += 1
                if status is not PulseStatus.ACKED:
                    self.missing.append(MissingPulse(frame, status))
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
