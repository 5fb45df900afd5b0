"""What happened to one frame's sync pulse: the one table of outcomes, and the groups of them.

:class:`PulseStatus` is the table. :meth:`SyncClient.send_pulse` returns an
*immediate* code (the loop stores it in a uint8 column of the frame row); a
pulse that went out (``SENT``) is resolved *later* by the reader thread to an
ACK (:meth:`SyncClient.drain_acks`) or to one of the later codes, reported per
frame id by :meth:`SyncClient.drain_missing` as a :class:`MissingPulse`.
``status.name.lower()`` is the name used in logs and docs.
"""

from __future__ import annotations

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
    #: immediate: another thread held the port's write lock for longer than the pulse path waits (0.5 ms)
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
