"""``SyncClient``: the host side of the sync device (implements ``SyncDevice``).

The 120 Hz loop calls :meth:`SyncClient.send_pulse`, a non-blocking enqueue
into a fixed ring (full -> the oldest request is dropped and recorded). A
writer thread sends PULSEs and the periodic PINGs; a reader thread owns the
link: it connects (HELLO/INFO with a version check, CONFIG/CONFIG_ACK, a burst
of PINGs), decodes every reply, and after a disconnect reopens the transport
until the device is back (found again by the identity in its URL). Pulses
that never got an ACK are recorded with their frame ids
(:meth:`drain_missing`); every fault has a counter (:meth:`counters`).

Records handed out (``drain_acks``/``drain_photodiode``) carry the device
time unwrapped to 64-bit µs and the host monotonic ns it maps to (clock sync
at the time of draining; -1 before the first PONG).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import NamedTuple

from firmware_bridge import messages as m
from firmware_bridge.clocksync import ClockSync
from firmware_bridge.hostlink import LinkCounters, LinkReader
from firmware_bridge.pulses import (BUSY, CLOSED, DISCONNECTED, QUEUE_OVERFLOW, REJECTED, STALE, AckTracker, Doorbell,
                                    MissingPulse, PulseRing)
from firmware_bridge.transports import DisconnectedError, Transport, open_transport
from vpigeon.errors import DeviceError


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


class SyncClient:
    """Talks to one sync device.

    Parameters
    ----------
    url_or_transport : str or Transport
        A transport URL (:func:`firmware_bridge.transports.open_transport`) or an unopened transport.
    config : messages.Config
        Sent on every (re)connect.
    clock : Clock, optional
        Host monotonic clock (``now_ns()``) used for enqueue times.
    queue_size : int
        Pulse requests buffered for the writer (drop-oldest beyond).
    stale_ms : float
        A queued request older than this is not sent (its frame is long gone); 0 = always send.
    ping_interval_s : float
        Clock-sync PING period after the connect burst.
    """

    def __init__(self, url_or_transport, config: m.Config | None = None, clock=None, queue_size: int = 64,
                 stale_ms: float = 100.0, ping_interval_s: float = 1.0, ack_timeout_ms: float = 500.0,
                 connect_timeout_s: float = 3.0, **transport_kwargs):
        t = url_or_transport
        self.transport: Transport = open_transport(t, **transport_kwargs) if isinstance(t, str) else t
        self.config = config or m.Config()
        self.clock = clock or _MonotonicClock()
        self.clock_sync = ClockSync()
        self.acks = AckTracker(int(ack_timeout_ms * 1e6))
        self._ring = PulseRing(queue_size)
        self._stale_ns = int(stale_ms * 1e6)
        self._ping_interval_ns = int(ping_interval_s * 1e9)
        self._ack_q: deque[tuple[int, int, int]] = deque(maxlen=100_000)
        self._pd_q: deque[tuple[int, int, int]] = deque(maxlen=100_000)
        self._events: deque[m.Message] = deque(maxlen=10_000)
        self._wake = Doorbell()
        self._stop = threading.Event()  # all threads
        self._writer_stop = threading.Event()  # the writer only (set first on close)
        self.link = LinkReader(self, connect_timeout_s)
        self.enqueued = 0
        self._writer: threading.Thread | None = None

    # --- lifecycle -------------------------------------------------------
    def open(self, wait: bool = True, timeout_s: float = 5.0) -> "SyncClient":
        """Start the threads; with ``wait``, block until the device is connected.

        Raises
        ------
        DeviceError
            When ``wait`` and no device answered within ``timeout_s`` (the client is closed).
        """
        self.link.start()
        self._writer = threading.Thread(target=self._run_writer, name="vpigeon-sync-writer", daemon=True)
        self._writer.start()
        if wait and not self.link.up.wait(timeout_s):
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

        Requests still queued are recorded as missing (``closed``). Idempotent, never raises on I/O;
        a device that misses the STOP goes safe by itself after its ``host_timeout_ms``.
        """
        if self._stop.is_set():
            return
        self._writer_stop.set()
        self._wake.ring()
        if self._writer is not None:
            self._writer.join(2.0)
        for frame_id in self._ring.pop_all():
            self.acks.record_missing(frame_id, CLOSED)
        if self.link.up.is_set():
            try:
                self.link.send(m.Stop())
                self.link.stopped.wait(0.5)
            except DisconnectedError:
                pass
        self._stop.set()
        self.link.join()
        self.transport.close()
        self.acks.sweep(2**62)  # whatever is still unacknowledged now never will be

    @property
    def connected(self) -> bool:
        return self.link.up.is_set()

    @property
    def info(self) -> m.Info | None:
        """The device's INFO from the latest connect."""
        return self.link.info

    def ping(self, count: int, interval_s: float = 0.01, timeout_s: float = 0.5) -> list:
        """Do ``count`` PING/PONG round trips now; return their ``PingSample``s (lost ones are absent).

        Not for the real-time path (it waits for each PONG); used by ``vpigeon device ping``.
        """
        out = []
        for _ in range(count):
            before = self.link.counters.pongs
            try:
                self.link.send_ping()
            except DisconnectedError:
                break
            deadline = time.monotonic() + timeout_s
            while self.link.counters.pongs == before and time.monotonic() < deadline:
                time.sleep(0.0005)
            if self.link.counters.pongs != before:
                out.append(self.link.ping_samples[-1])
            time.sleep(interval_s)
        return out

    # --- the real-time path ----------------------------------------------
    def send_pulse(self, frame_id: int) -> None:
        """Queue a PULSE for ``frame_id``; never blocks, never raises on I/O."""
        dropped = self._ring.push(frame_id, self.clock.now_ns())
        self.enqueued += 1
        if dropped >= 0:
            self.acks.record_missing(dropped, QUEUE_OVERFLOW)
        self._wake.ring()

    def on_present(self, patch_on: bool, host_ns: int) -> None:
        """Display seam: the frame just presented had the photodiode patch on/off.

        Forwarded to a simulated device (``sim://``), whose photodiode then
        sees the edge; a real device sees the real screen, so this is a no-op.
        """
        hook = getattr(self.transport, "on_present", None)
        if hook is not None:
            hook(patch_on, host_ns)

    # --- writer thread ---------------------------------------------------
    def _run_writer(self) -> None:
        next_ping = 0
        while not self._writer_stop.is_set():
            if not self.link.up.wait(0.05):
                self._discard_stale()
                continue
            now = self.clock.now_ns()
            if now >= next_ping:
                next_ping = now + self._ping_interval_ns
                self._guarded(self.link.send_ping)
            item = self._ring.pop()
            if item is None:
                self._wake.wait(min(0.1, max(next_ping - now, 0) / 1e9))
                continue
            frame_id, t_enq = item
            if self._stale_ns and now - t_enq > self._stale_ns:
                self.acks.record_missing(frame_id, STALE)
                continue
            self._guarded(self._send_pulse_now, frame_id)

    def _send_pulse_now(self, frame_id: int) -> None:
        self.link.send(m.Pulse(frame_id & 0xFFFFFFFF, 0), pulse_frame_id=frame_id)

    def _guarded(self, fn, *args) -> None:
        gen = self.link.generation
        try:
            fn(*args)
        except DisconnectedError as exc:
            self.link.lost(gen, exc)

    def _discard_stale(self) -> None:
        """While the link is down, requests older than ``stale_ms`` are dropped (recorded)."""
        if self._stale_ns:
            for frame_id in self._ring.drop_older_than(self.clock.now_ns() - self._stale_ns):
                self.acks.record_missing(frame_id, STALE)

    def _on_link_up(self, connect_started_ns: int) -> None:
        """Called by the reader after each (re)connect: requests from before it are not sent late."""
        for frame_id in self._ring.drop_older_than(connect_started_ns):
            self.acks.record_missing(frame_id, DISCONNECTED)

    # --- events from the reader (called by LinkReader) -------------------
    def _on_ack(self, msg: m.Ack, device_us: int, rx_ns: int) -> None:
        if self.acks.on_ack(msg.frame_id):
            self._ack_q.append((msg.frame_id, device_us, rx_ns))

    def _on_photodiode(self, msg: m.Photodiode, device_us: int) -> None:
        self._pd_q.append((msg.edge, device_us, msg.count))

    def _on_error(self, msg: m.Error) -> None:
        self._events.append(msg)
        if msg.ref_type == m.Pulse.TYPE and msg.code in (m.ERR_BUSY, m.ERR_BAD_ARG):
            self.acks.on_refused(msg.ref_seq, BUSY if msg.code == m.ERR_BUSY else REJECTED)

    def _on_event(self, msg: m.Message) -> None:
        self._events.append(msg)

    # --- consumers (off the real-time path) ------------------------------
    def drain_acks(self) -> list[AckRecord]:
        """ACKs received since the last call, oldest first."""
        out = []
        while self._ack_q:
            fid, dev_us, rx_ns = self._ack_q.popleft()
            out.append(AckRecord(fid, dev_us, self.clock_sync.to_host_ns(dev_us), rx_ns))
        return out

    def drain_photodiode(self) -> list[PhotodiodeRecord]:
        """Photodiode edges received since the last call, oldest first."""
        out = []
        while self._pd_q:
            edge, dev_us, count = self._pd_q.popleft()
            out.append(PhotodiodeRecord(edge, dev_us, self.clock_sync.to_host_ns(dev_us), count))
        return out

    def drain_events(self) -> list[m.Message]:
        """HEARTBEAT, ERROR, STOPPED, INFO and CONFIG_ACK messages since the last call."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def drain_missing(self) -> list[MissingPulse]:
        """Frames that got no acknowledged pulse since the last call, with the reason."""
        self.acks.sweep(self.clock.now_ns())
        out = []
        while self.acks.missing:
            out.append(self.acks.missing.popleft())
        return out

    def counters(self) -> dict[str, int]:
        """A snapshot of every counter (names in the keys)."""
        c: LinkCounters = self.link.counters
        d = self.link.decoder.counters
        out = {"enqueued": self.enqueued, "queued_now": len(self._ring), "sent": c.pulses_sent,
               "acked": self.acks.acked, "pending_acks": len(self.acks),
               "unexpected_acks": self.acks.unexpected_acks}
        out.update({f"missing_{k}": v for k, v in self.acks.counts.items()})
        out.update({"crc_errors": d.crc_errors, "cobs_errors": d.cobs_errors, "short_frames": d.short_frames,
                    "overruns": d.overruns, "partial_frames": d.partial, "frames": d.frames,
                    "bytes_in": d.bytes_in})
        out.update(c.as_dict())
        return out
