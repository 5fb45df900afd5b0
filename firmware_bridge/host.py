"""``SyncClient``: the host side of the sync device (implements ``SyncDevice``).

The 120 Hz loop thread calls :meth:`SyncClient.send_pulse` right after each
present: the pulse is encoded into a preallocated buffer and written to the
port *now*, by that thread, with one non-blocking write
(:class:`~firmware_bridge.portwriter.PortWriter`); a pulse that cannot go out
now is not sent (never queued, so never late) and the returned
:class:`~firmware_bridge.pulses.PulseStatus` says why. With firmware >= 0.2
it carries a deadline, so a pulse held up on its way is refused by the
device rather than emitted late. The :class:`~firmware_bridge.hostlink.Link`
owns the port and its reader thread (handshake, replies, reconnects,
liveness, reboots, PINGs) and reports to this client only through the
:class:`~firmware_bridge.linkevents.LinkListener` callbacks. Pulses that
went out but got no ACK are reported per frame by :meth:`drain_missing`,
link changes with the first frame they affected by :meth:`drain_link_events`;
every fault has a counter (:meth:`counters`).

Records handed out (``drain_acks``/``drain_photodiode``) carry the device
time unwrapped to 64-bit µs and the host monotonic ns it maps to (clock sync
of its own device clock at the time of draining; -1 before the first PONG).
Every queue is bounded (a log writer drains them every second or so);
overflows are counted.
"""

from __future__ import annotations

import time
from collections import deque
from typing import NamedTuple

from firmware_bridge import messages as m
from firmware_bridge.clocksync import ClockSync
from firmware_bridge.hostlink import Link
from firmware_bridge.linkevents import LinkEvent
from firmware_bridge.pulses import IMMEDIATE, LATER, MissingPulse, PulseStatus
from firmware_bridge.transports import DisconnectedError, Transport, open_transport
from vpigeon.errors import DeviceError

#: records held for the drains (2048 ACKs: 17 s at 120 Hz)
ACK_QUEUE, PHOTODIODE_QUEUE, EVENT_QUEUE, LINK_EVENT_QUEUE = 2048, 2048, 256, 256
#: what the host configures unless told otherwise: the protocol defaults, but a HEARTBEAT every
#: 100 ms, so that the default liveness timeout (three heartbeats) catches a hung device in 0.3 s
DEFAULT_CONFIG = m.Config(heartbeat_ms=100)


class AckRecord(NamedTuple):
    frame_id: int
    device_us: int  # leading edge, device clock, unwrapped
    host_ns: int  # the same instant on the host monotonic clock (-1 if not synced)
    rx_host_ns: int  # when the ACK was received


class PhotodiodeRecord(NamedTuple):
    edge: int  # 1 rising, 0 falling
    device_us: int
    host_ns: int
    count: int  # device's edge counter (gaps = missed events)


class _MonotonicClock:
    def now_ns(self) -> int:
        return time.monotonic_ns()


def _bounded_append(q: deque, item, overflow: list, key: int) -> None:
    if len(q) == q.maxlen:
        overflow[key] += 1
    q.append(item)


class SyncClient:
    """Talks to one sync device.

    Parameters
    ----------
    url_or_transport : str or Transport
        A transport URL (:func:`firmware_bridge.transports.open_transport`) or an unopened transport.
    config : messages.Config
        Sent on every (re)connect (default :data:`DEFAULT_CONFIG`).
    clock : Clock, optional
        Host monotonic clock (``now_ns()``).
    ping_interval_s : float
        Clock-sync PING period after the connect burst.
    ack_timeout_ms : float
        A pulse without ACK after this long is ``NO_ACK``.
    connect_timeout_s : float
        How long one connect attempt waits for INFO.
    liveness_timeout_ms : float, optional
        Nothing valid from the device for this long: link down (``LINK_TIMEOUT``), reconnect.
        Default three heartbeat intervals (0.3 s with the default config); 0 = never.
    max_pulse_delay_ms : float
        With firmware >= 0.2 every pulse carries a deadline this far past its frame's
        present (less the clock mapping's uncertainty); the device refuses it
        (``LATE``) rather than emit it later.
    """

    def __init__(self, url_or_transport, config: m.Config | None = None, clock=None, ping_interval_s: float = 1.0,
                 ack_timeout_ms: float = 500.0, connect_timeout_s: float = 3.0,
                 liveness_timeout_ms: float | None = None, max_pulse_delay_ms: float = 4.0, **transport_kwargs):
        t = url_or_transport
        transport: Transport = open_transport(t, **transport_kwargs) if isinstance(t, str) else t
        self.config = config or DEFAULT_CONFIG
        self.clock = clock or _MonotonicClock()
        self.link = Link(transport, self, self.config, self.clock, ping_interval_s, ack_timeout_ms,
                         connect_timeout_s, liveness_timeout_ms, max_pulse_delay_ms)
        self._write_pulse = self.link.writer.write_pulse
        self._ack_q: deque[tuple[int, int, int, int]] = deque(maxlen=ACK_QUEUE)
        self._pd_q: deque[tuple[int, int, int, int]] = deque(maxlen=PHOTODIODE_QUEUE)
        self._events: deque[m.Message] = deque(maxlen=EVENT_QUEUE)
        self._link_events: deque[LinkEvent] = deque(maxlen=LINK_EVENT_QUEUE)
        self._overflow = [0, 0, 0, 0]  # acks, photodiode, events, link events dropped from full queues
        self._pulse_counts = [0] * len(PulseStatus)  # immediate outcomes (loop thread only)
        self._started = self._closed = False

    @property
    def transport(self) -> Transport:
        return self.link.transport

    @property
    def clock_sync(self) -> ClockSync:
        return self.link.clock_sync

    # --- lifecycle -------------------------------------------------------
    def open(self, wait: bool = True, timeout_s: float = 5.0) -> "SyncClient":
        """Start the reader thread; with ``wait``, block until the device is connected.

        With ``wait=False`` it returns at once and never fails: until the
        device appears, ``send_pulse`` returns ``NO_DEVICE``.

        Raises
        ------
        DeviceError
            When ``wait`` and no device answered within ``timeout_s`` (the client is closed).
        """
        if not self._started:
            self._started = True
            self.link.start()
        if wait and not self.link.connected.wait(timeout_s):
            err = self.link.last_error
            self.close()
            hint = None if err is None or isinstance(err, DisconnectedError) else getattr(err, "hint", None)
            raise DeviceError(f"sync device at {self.transport.url!r} did not connect within {timeout_s} s"
                              + (f": {err}" if err else ""), hint=hint)
        return self

    def __enter__(self) -> "SyncClient":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop sending pulses, send STOP (outputs to their idle level), wait up to 0.5 s for STOPPED.

        Pulses still unacknowledged are recorded as ``CLOSED``. Idempotent, never raises on I/O;
        a device that misses the STOP goes safe by itself after its ``host_timeout_ms``.
        """
        if self._closed:
            return
        self._closed = True
        self.link.close()

    @property
    def connected(self) -> bool:
        return self.link.connected.is_set()

    @property
    def info(self) -> m.Info | None:
        """The device's INFO from the latest connect."""
        return self.link.info

    def ping(self, count: int, interval_s: float = 0.01, timeout_s: float = 0.5) -> list:
        """Do ``count`` PING/PONG round trips now; return their ``PingSample``s (lost ones are absent).

        Not for the real-time path (it waits for each PONG); used by ``vpigeon device ping``.
        """
        out, c = [], self.link.counters
        for _ in range(count):
            before = c.pongs
            try:
                self.link.send_ping()
            except DisconnectedError:
                break
            deadline = time.monotonic() + timeout_s
            while c.pongs == before and time.monotonic() < deadline:
                time.sleep(0.0005)
            if c.pongs != before:
                out.append(self.link.ping_samples[-1])
            time.sleep(interval_s)
        return out

    # --- the real-time path ----------------------------------------------
    def send_pulse(self, frame_id: int, presented_ns: int = -1) -> PulseStatus:
        """Write the PULSE of ``frame_id`` now, from this thread; never blocks, never raises on I/O.

        ``presented_ns``: host ns at which the frame was presented (-1: now); the
        device refuses the pulse (``LATE``) rather than start it more than
        ``max_pulse_delay_ms`` after that.

        Returns ``SENT`` or why it was not sent (``NO_DEVICE``, ``DISCONNECTED``,
        ``WOULD_BLOCK``, ``CONTENDED``, ``QUEUE_FULL``, ``CLOSED``); a pulse not
        sent now is never sent later.
        """
        status = self._write_pulse(frame_id, presented_ns)
        self._pulse_counts[status] += 1
        return status

    def on_present(self, patch_on: bool, host_ns: int) -> None:
        """Display seam: the frame just presented had the photodiode patch on/off.

        Forwarded to a simulated device (``sim://``), whose photodiode then
        sees the edge; a real device sees the real screen, so this is a no-op.
        """
        hook = getattr(self.link.transport, "on_present", None)
        if hook is not None:
            hook(patch_on, host_ns)

    # --- LinkListener (called by the link's reader thread) ---------------
    def on_ack(self, frame_id: int, device_us: int, rx_ns: int, epoch: int) -> None:
        _bounded_append(self._ack_q, (frame_id, device_us, rx_ns, epoch), self._overflow, 0)

    def on_photodiode(self, edge: int, device_us: int, count: int, epoch: int) -> None:
        _bounded_append(self._pd_q, (edge, device_us, count, epoch), self._overflow, 1)

    def on_message(self, msg: m.Message) -> None:
        _bounded_append(self._events, msg, self._overflow, 2)

    def on_link_event(self, event: LinkEvent) -> None:
        _bounded_append(self._link_events, event, self._overflow, 3)

    # --- consumers (off the real-time path) ------------------------------
    def drain_acks(self) -> list[AckRecord]:
        """ACKs received since the last call, oldest first.

        ``host_ns`` maps the device time with the clock sync of the device clock it
        came in (-1 when that fit is gone: never across a reboot with the wrong one).
        """
        out, q, to_host = [], self._ack_q, self.clock_sync.to_host_ns
        while q:
            fid, dev_us, rx_ns, epoch = q.popleft()
            out.append(AckRecord(fid, dev_us, to_host(dev_us, epoch), rx_ns))
        return out

    def drain_photodiode(self) -> list[PhotodiodeRecord]:
        """Photodiode edges received since the last call, oldest first (mapped like ``drain_acks``)."""
        out, q, to_host = [], self._pd_q, self.clock_sync.to_host_ns
        while q:
            edge, dev_us, count, epoch = q.popleft()
            out.append(PhotodiodeRecord(edge, dev_us, to_host(dev_us, epoch), count))
        return out

    def drain_link_events(self) -> list[LinkEvent]:
        """Link changes since the last call: ``(kind, first_frame_id, host_ns, detail)``, oldest first.

        ``kind`` is a :class:`~firmware_bridge.linkevents.LinkEventKind` (``.value`` is the
        session log's kind: ``device_connect``, ``device_disconnect``, ``device_timeout``,
        ``device_reboot``); ``first_frame_id`` the first frame whose pulse it affected.
        """
        out, q = [], self._link_events
        while q:
            out.append(q.popleft())
        return out

    def drain_events(self) -> list[m.Message]:
        """HEARTBEAT, ERROR, STOPPED, INFO and CONFIG_ACK messages since the last call."""
        out, q = [], self._events
        while q:
            out.append(q.popleft())
        return out

    def drain_missing(self) -> list[MissingPulse]:
        """Frames whose SENT pulse got no ACK since the last call: ``(frame_id, status)``, oldest first.

        ``status`` is a later :class:`PulseStatus` (``NO_ACK``, ``BUSY``, ``REJECTED``,
        ``DISCONNECTED``, ``CLOSED``, ...; ``FIRED``: the edge happened, its ACK was
        lost and its time is unknown); frames whose pulse was never sent are not here
        (``send_pulse`` returned why).
        """
        out, q = [], self.link.ledger.missing
        while q:
            out.append(q.popleft())
        return out

    def counters(self) -> dict[str, int]:
        """A snapshot of every counter (names in the keys); cheap enough to log every few seconds."""
        c, d, led = self.link.counters, self.link.decoder.counters, self.link.ledger
        sent_counts, later = self._pulse_counts, led.counts
        out = {"pulses_" + s.name.lower(): sent_counts[s] for s in _IMMEDIATE_KEYS}
        out.update({"acked": later[PulseStatus.ACKED], "pending_acks": led.in_flight(),
                    "unexpected_acks": led.unexpected_acks, "pulses_revised": led.revised,
                    "edges_unattributed": led.edges_unattributed, "edge_count_mismatches": led.count_mismatches,
                    "overflow_missing": led.missing_overflow,
                    "overflow_acks": self._overflow[0], "overflow_photodiode": self._overflow[1],
                    "overflow_events": self._overflow[2], "overflow_link_events": self._overflow[3]})
        out.update({"missing_" + s.name.lower(): later[s] for s in _LATER_KEYS})
        out.update({"crc_errors": d.crc_errors, "cobs_errors": d.cobs_errors, "short_frames": d.short_frames,
                    "overruns": d.overruns, "partial_frames": d.partial, "frames": d.frames,
                    "bytes_in": d.bytes_in})
        out.update(c.as_dict())
        cs = self.link.clock_sync  # the deadline margin (PULSE_BY) and the ACK mapping rest on it
        out["clock_uncertainty_us"] = int(min(cs.uncertainty_ns, 1e12) // 1000)
        out["sent"] = c.pulses_sent
        return out


_IMMEDIATE_KEYS = tuple(s for s in PulseStatus if s in IMMEDIATE)
_LATER_KEYS = tuple(s for s in PulseStatus if s in LATER and s is not PulseStatus.ACKED)
