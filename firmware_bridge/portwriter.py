"""The one write path to the sync device: ``seq`` numbering, the write lock, the pulse fast path.

Every message gets the next ``seq`` and goes out under one short lock (seq
allocation + encode + one write), so the device sees the seqs in wire order.
:meth:`PortWriter.write_pulse` -- the loop thread's call, right after present
-- takes that lock waiting at most ``LOCK_WAIT_S`` (a PING's write holds it for
tens of µs; a 60-minute storm lost 131 pulses an hour as ``contended`` when
the pulse path did not wait at all), encodes into a preallocated buffer and
does one non-blocking write: a pulse that finds the lock still held, the link
down or the OS buffer full is not sent, and its
:class:`~firmware_bridge.pulses.PulseStatus` says why. Nothing is queued.

So that the loop thread never finds the lock held, the reader thread writes
its periodic clock-sync PING only *late in a frame* while pulses flow
(:meth:`PortWriter.maybe_ping`): between ``PING_WINDOW`` (fractions of the
measured pulse period) after the latest pulse write -- after the render work
that follows a present, before the next pulse -- with a lock it does not
wait for, so a PING rarely meets a pulse (and then delays it by its write). An earlier design let the next
pulse write carry the PING; the PINGs then saw the pulses' host -> device
delay (the kernel's pty flush waits behind the rig's render threads right
after present) and the clock fit learnt it as offset and drift: up to 11 ms
of mapping error (docs/reliability.md). ``PING_MODE = "with_pulse"`` keeps
that design for the comparison in ``benchmarks/soak_clock_bias.py``.

With firmware that knows it, a pulse goes out as PULSE_BY with a deadline:
the present time mapped to device time (clock sync) plus ``max_pulse_delay_us``,
less the mapping's uncertainty (so that the edge is never later than that
after present in host time, not only in the device's estimate of it); a pulse
held up anywhere on its way is then refused by the device (ERROR LATE)
instead of being emitted late.
"""

from __future__ import annotations

import math
import threading

from firmware_bridge import messages as m
from firmware_bridge.clocksync import ClockSync
from firmware_bridge.linkevents import LinkCounters
from firmware_bridge.pulses import PulseLedger, PulseStatus
from firmware_bridge.transports import DisconnectedError, Transport

#: the longest the pulse path waits for the write lock (s): a PING's write is tens of µs; a holder
#: preempted for longer costs the pulse (CONTENDED), never the frame's deadline (4 ms after present)
LOCK_WAIT_S = 0.0005
#: PING tokens awaiting their PONG (older ones are forgotten: lost PONGs)
PINGS_OUTSTANDING = 64
#: pulses "flow" while the latest went out this recently: PINGs then go between frames
PING_HANDOFF_NS = 100_000_000
#: while pulses flow, a due PING goes out alone between these fractions of the pulse period after the
#: latest pulse write: late in the frame (the render work after a present is done), before the next pulse
PING_WINDOW = (0.55, 0.85)
#: "between_frames" (PINGs alone, between pulses) or "with_pulse" (the next pulse write carries it)
PING_MODE = "between_frames"
#: PING period while the clock sync has no fitted rate (after a connect), ns
RATE_FIT_PING_INTERVAL_NS = 250_000_000
_DELIMITER = b"\x00"


class PortWriter:
    """Writes to ``transport`` for a :class:`~firmware_bridge.hostlink.Link`.

    Attributes
    ----------
    lock : threading.Lock
        Held around every write, and by the link around anything that changes
        whether pulses may go out (``up``), closes the port or resolves the ledger.
    up : bool
        Pulses may be written; read without the lock by the fast path.
    down_status : PulseStatus
        What a pulse gets while ``up`` is False.
    deadlines : bool
        The device takes PULSE_BY (firmware >= 0.2), set per handshake.
    """

    def __init__(self, transport: Transport, clock, clock_sync: ClockSync, ledger: PulseLedger,
                 counters: LinkCounters, ping_interval_ns: int, max_pulse_delay_us: int):
        self.transport, self.clock, self.clock_sync = transport, clock, clock_sync
        self.ledger, self.counters = ledger, counters
        self.ping_interval_ns, self.max_pulse_delay_us = ping_interval_ns, max_pulse_delay_us
        self.lock = threading.Lock()
        self.up = False
        self.down_status = PulseStatus.NO_DEVICE
        self.deadlines = False
        self._deadline_us = -1  # the last PULSE_BY's u32 deadline (device us), -1: none
        #: the frame id of the latest ``write_pulse`` call, whatever its outcome (-1: none yet)
        self.last_frame_asked = -1
        #: host ns at which each PING awaiting its PONG was written, by token
        self.ping_h0: dict[int, int] = {}
        self.write_error: Exception | None = None
        self._seq = 0
        self._torn = False  # a write left part of a frame on the wire: the next write starts with 0x00
        self._encoder = m.PulseEncoder()
        self._token = 0
        self._next_ping_ns = 0
        self._ping_request = -1  # token of a PING the next pulse write should carry
        self._ping_request_ns = 0
        self._last_pulse_ns = -(1 << 62)
        self._pulse_period_ns = 8_333_333.0  # EWMA of the interval between pulse writes

    def new_connection(self, now_ns: int) -> None:
        """A new conversation (call with :attr:`lock` held): no torn frame, no PING request, PINGs afresh."""
        self._torn, self._ping_request = False, -1
        self.ping_h0.clear()
        self._next_ping_ns = now_ns + self._ping_interval_ns()
        self.write_error = None

    # --- the loop thread's path ---------------------------------------------------------
    def write_pulse(self, frame_id: int, presented_ns: int = -1) -> PulseStatus:
        """Write the pulse of ``frame_id`` now, from the calling thread; never waits, never raises on I/O.

        ``presented_ns`` (host ns; -1: now) is when its frame was presented: the
        PULSE_BY deadline counts from there.
        """
        self.last_frame_asked = frame_id
        if not self.up:
            return self.down_status
        lock = self.lock
        if not lock.acquire(False):
            if not lock.acquire(True, LOCK_WAIT_S):
                return PulseStatus.CONTENDED
            self.counters.pulse_lock_waits += 1
        try:
            if not self.up:
                return self.down_status
            ledger = self.ledger
            if ledger.full():
                return PulseStatus.QUEUE_FULL
            seq, token, t_ns = self._seq, self._ping_request, self.clock.now_ns()
            n_pulse = self._encode(seq, frame_id, t_ns if presented_ns < 0 else presented_ns)
            n = self._encoder.ping_after(n_pulse, (seq + 1) & 0xFF, token) if token >= 0 else n_pulse
            slot = ledger.publish(frame_id, seq, t_ns, self._deadline_us)
            written = self._write_nowait(self._encoder.view(n))
            ledger.complete(slot, written >= n_pulse)
            if written <= 0:
                return PulseStatus.DISCONNECTED if written < 0 else PulseStatus.WOULD_BLOCK
            interval = t_ns - self._last_pulse_ns
            if interval < PING_HANDOFF_NS:
                self._pulse_period_ns += 0.05 * (interval - self._pulse_period_ns)
            self._last_pulse_ns = t_ns
            self._seq = (seq + 1) & 0xFF  # a torn frame's seq may have been seen
            if token >= 0 and written > n_pulse:
                self._seq = (seq + 2) & 0xFF
                self._ping_request = -1
                if written == n:
                    self.ping_h0[token] = t_ns
                    self.counters.pings_with_pulse += 1
            if written < n_pulse:
                return PulseStatus.WOULD_BLOCK
            self.counters.pulses_sent += 1
            return PulseStatus.SENT
        finally:
            lock.release()

    def _encode(self, seq: int, frame_id: int, presented_ns: int) -> int:
        """PULSE_BY due ``max_pulse_delay_us`` after ``presented_ns``, less the clock mapping's uncertainty.

        Leaves the u32 deadline in ``_deadline_us`` (-1: a PULSE, no deadline) for the ledger.
        """
        self._deadline_us = -1
        if self.deadlines:
            device_us = self.clock_sync.to_device_us(presented_ns)
            if device_us >= 0:
                self.counters.sent_with_deadline += 1
                budget_us = self.max_pulse_delay_us
                # an uncertainty past the budget puts the deadline before present: refused LATE, never late
                margin_us = min(self.clock_sync.uncertainty_at_ns(device_us + budget_us) / 1000.0, 2.0 * budget_us)
                deadline_us = (device_us + budget_us - math.ceil(margin_us)) & 0xFFFFFFFF
                self._deadline_us = deadline_us
                return self._encoder.pulse_by(seq, frame_id, deadline_us)
        return self._encoder.pulse(seq, frame_id)

    def _write_nowait(self, wire) -> int:
        """Bytes of ``wire`` written now (0: buffer full, -1: link lost); a short write marks the wire torn."""
        tr = self.transport
        try:
            if self._torn:
                if tr.write_nowait(_DELIMITER) != 1:
                    return 0
                self._torn = False
            n = tr.write_nowait(wire)
        except DisconnectedError as exc:
            self.up, self.down_status, self.write_error = False, PulseStatus.DISCONNECTED, exc
            return -1
        if 0 < n < len(wire):
            self._torn = True
            self.counters.pulse_writes_torn += 1
        return n

    # --- everything else (waits if need be; not for the loop thread) --------------------
    def send(self, msg: m.Message) -> int:
        """Encode with the next ``seq`` and write all of it; returns the seq. Raises DisconnectedError."""
        with self.lock:
            return self.send_locked(msg)

    def send_locked(self, msg: m.Message) -> int:
        """:meth:`send` for a caller that holds :attr:`lock`."""
        seq = self._seq
        wire = m.encode(msg, seq)
        if type(msg) is m.Ping:
            self.ping_h0[msg.token] = self.clock.now_ns()
            self.counters.pings_sent += 1
        if self._torn:
            self.transport.write(_DELIMITER)
            self._torn = False
        self.transport.write(wire)
        self._seq = (seq + 1) & 0xFF
        return seq

    def send_ping(self) -> None:
        """Send a PING now, from this thread (the connect burst, ``SyncClient.ping``)."""
        self.send(m.Ping(self._next_token()))

    def _ping_between_frames(self, now_ns: int) -> None:
        if now_ns < self._next_ping_ns:
            return
        lo, hi = self._window(now_ns)
        overdue = now_ns - self._next_ping_ns > PING_HANDOFF_NS  # the window never came: send anyway
        if not (lo <= now_ns <= hi or overdue):
            return  # too early in this frame, or the next pulse is near: the reader wakes at the window
        if not self.lock.acquire(False):
            return  # the loop thread is writing a pulse: next wake-up
        try:
            self._next_ping_ns = now_ns + self._ping_interval_ns()
            self.send_locked(m.Ping(self._next_token()))
        finally:
            self.lock.release()

    def _ping_interval_ns(self) -> int:
        """Until the clock rate is fitted, PING every ``RATE_FIT_PING_INTERVAL_NS`` (the deadline's margin
        shrinks as soon as the fit has its span), then every ``ping_interval_ns``."""
        if self.clock_sync.rate_fitted:
            return self.ping_interval_ns
        return min(self.ping_interval_ns, RATE_FIT_PING_INTERVAL_NS)

    def _next_token(self) -> int:
        self._token = (self._token + 1) & 0xFFFFFFFF
        if len(self.ping_h0) > PINGS_OUTSTANDING:
            self.ping_h0.clear()  # PONGs lost long ago
        return self._token

    def ping_due_in_s(self, now_ns: int) -> float:
        """Seconds until :meth:`maybe_ping` has something to do (the reader's read timeout is no longer)."""
        if PING_MODE == "between_frames":
            due = max(self._next_ping_ns, self._window(now_ns)[0])
        else:
            due = self._ping_request_ns + PING_HANDOFF_NS if self._ping_request >= 0 else self._next_ping_ns
        return max(due - now_ns, 0) / 1e9

    def _window(self, now_ns: int) -> tuple[int, int]:
        """(from, to) host ns in which a PING may go out now (pulses flowing: late in this frame)."""
        last = self._last_pulse_ns
        if now_ns - last >= PING_HANDOFF_NS:
            return now_ns, now_ns + PING_HANDOFF_NS  # no pulses flowing: any time
        period = self._pulse_period_ns
        return last + int(PING_WINDOW[0] * period), last + int(PING_WINDOW[1] * period)

    def maybe_ping(self, now_ns: int) -> None:
        """(Reader thread) When a PING is due: while pulses flow, write it between two frames' pulses
        (``PING_WINDOW_NS`` after the latest, without waiting for the lock), else now."""
        if PING_MODE == "between_frames":
            self._ping_between_frames(now_ns)
            return
        if self._ping_request >= 0:
            if now_ns - self._ping_request_ns < PING_HANDOFF_NS:
                return
            with self.lock:
                token, self._ping_request = self._ping_request, -1
                if token >= 0:
                    self.send_locked(m.Ping(token))
            return
        if now_ns < self._next_ping_ns:
            return
        self._next_ping_ns = now_ns + self._ping_interval_ns()
        token = self._next_token()
        if now_ns - self._last_pulse_ns < PING_HANDOFF_NS:
            self._ping_request_ns = now_ns
            self._ping_request = token
        else:
            self.send(m.Ping(token))
