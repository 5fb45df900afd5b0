"""The seam between :class:`firmware_bridge.hostlink.Link` and its owner: what the link reports.

:class:`LinkListener` is the small Protocol of callbacks the link's reader
thread calls (``SyncClient`` implements it); :class:`LinkEvent` is a change
of the link's state with the first frame it affected; :class:`LinkCounters`
are the link's running totals.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import Enum
from typing import NamedTuple, Protocol

from firmware_bridge import messages as m


class LinkEventKind(str, Enum):
    """What happened to the link (the value is the session log's event kind)."""

    CONNECT = "device_connect"  #: handshake done: pulses go out from ``first_frame_id`` on
    DISCONNECT = "device_disconnect"  #: the transport failed (unplugged, port closed)
    TIMEOUT = "device_timeout"  #: nothing valid arrived for the liveness timeout (a hung device)
    REBOOT = "device_reboot"  #: the device rebooted with the port open
    #: a HEARTBEAT's count of edges settled NO_ACK pulses (all FIRED, all NO_EDGE, or how many fired)
    EDGE_COUNT = "device_edge_count"


class LinkEvent(NamedTuple):
    """A link state change.

    ``first_frame_id`` is the first frame whose pulse it affected: the oldest
    pulse still unacknowledged then (resolved by it), else the frame after the
    last one the loop asked a pulse for; -1 before any pulse was asked.
    ``host_ns`` is when the link noticed (host monotonic).
    """

    kind: LinkEventKind
    first_frame_id: int
    host_ns: int
    detail: str


@dataclass
class LinkCounters:
    """Link-level running totals (see :meth:`SyncClient.counters`)."""

    connects: int = 0
    reconnects: int = 0
    disconnects: int = 0
    link_timeouts: int = 0
    reboots: int = 0
    handshake_failures: int = 0
    pulses_sent: int = 0
    sent_with_deadline: int = 0
    pulse_writes_torn: int = 0
    pulse_lock_waits: int = 0  # pulses that waited (at most portwriter.LOCK_WAIT_S) for a PING's write
    pings_sent: int = 0
    pings_with_pulse: int = 0
    pongs: int = 0
    unexpected_pongs: int = 0
    heartbeats: int = 0
    device_errors: int = 0
    malformed_unknown_type: int = 0
    malformed_bad_length: int = 0
    wrong_direction: int = 0
    seq_lost: int = 0
    seq_duplicates: int = 0
    photodiode_events: int = 0
    photodiode_missed: int = 0
    config_mismatch: int = 0
    device_host_timeouts: int = 0
    acks_recovered: int = 0  # lost ACKs whose edge time a later ACK_MASK carried
    ack_mask_repeats: int = 0  # ACK_MASKs the device repeated after a HEARTBEAT (frame already resolved)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class LinkListener(Protocol):
    """What a :class:`~firmware_bridge.hostlink.Link` reports to its owner (from the reader thread).

    ``epoch`` is the clock-sync epoch the device time belongs to
    (:attr:`firmware_bridge.clocksync.ClockSync.epoch`).
    """

    def on_ack(self, frame_id: int, device_us: int, rx_ns: int, epoch: int) -> None:
        """The device ACKed the pulse of ``frame_id``: leading edge at ``device_us`` (unwrapped)."""
        ...

    def on_photodiode(self, edge: int, device_us: int, count: int, epoch: int) -> None:
        """A photodiode edge (1 rising, 0 falling) at ``device_us``; ``count`` edges since boot."""
        ...

    def on_message(self, msg: m.Message) -> None:
        """INFO, CONFIG_ACK, HEARTBEAT, STOPPED or ERROR as received."""
        ...

    def on_link_event(self, event: LinkEvent) -> None:
        """The link came up, went down, timed out, or the device rebooted."""
        ...
