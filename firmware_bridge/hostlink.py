"""The link to one sync device: the conversation, the reader thread, and the one write path.

:class:`Link` owns the transport and everything said on it. Its reader
thread (re)connects with the conversation of PROTOCOL.md section 7 (a lone
``0x00`` so the device's receiver is in sync, HELLO until INFO, version
check, CONFIG until CONFIG_ACK, a burst of PINGs), then reads and dispatches
replies until the transport reports a disconnect, and starts over with a
bounded back-off. It resolves every PULSE written (the :class:`~firmware_bridge.
pulses.PulseLedger`) and reports what its owner needs through the small
:class:`LinkListener` Protocol -- the only seam between the link and
:class:`firmware_bridge.host.SyncClient`.

Writes: every message gets its ``seq`` and goes out under one short write
lock (seq allocation + encode + one write), so the device sees the seq in
wire order. :meth:`Link.write_pulse` -- the loop thread's path -- takes that
lock without waiting (``acquire(blocking=False)``): a pulse that finds the
lock held, the link down or the OS buffer full is not sent, and its
:class:`~firmware_bridge.pulses.PulseStatus` says why. So that it never
finds the lock held in steady state, the loop thread is then the only
writer: while pulses flow, the reader thread does not write its periodic
clock-sync PING itself but asks for it, and the next pulse write carries the
PING right behind the PULSE (one write, ``seq`` and ``seq + 1``; the PING's
send time is the pulse's). The reader writes only during the handshake, at
STOP, and PINGs when no pulse has gone out for ``PING_HANDOFF_NS``.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import asdict, dataclass
from typing import Protocol

from firmware_bridge import messages as m
from firmware_bridge.clocksync import ClockSync, PingSample, Unwrapper32
from firmware_bridge.codec import FrameDecoder, SeqTracker
from firmware_bridge.pulses import PulseLedger, PulseStatus
from firmware_bridge.transports import DisconnectedError, Transport
from vpigeon.errors import DeviceError

PING_BURST = 8
HELLO_RESEND_S = 0.2
#: the reader thread's read timeout: the cadence of ACK-timeout sweeps and PING checks
READ_TIMEOUT_S = 0.05
#: PING tokens awaiting their PONG (older ones are forgotten: lost PONGs)
PINGS_OUTSTANDING = 64
#: a PING is handed to the pulse writer while a pulse went out this recently; not taken so long: sent here
PING_HANDOFF_NS = 100_000_000
_DELIMITER = b"\x00"


@dataclass
class LinkCounters:
    """Link-level running totals (see :meth:`SyncClient.counters`)."""

    connects: int = 0
    reconnects: int = 0
    disconnects: int = 0
    handshake_failures: int = 0
    pulses_sent: int = 0
    pulse_writes_torn: int = 0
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

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class LinkListener(Protocol):
    """What a :class:`Link` reports to its owner (called from the reader thread)."""

    def on_ack(self, frame_id: int, device_us: int, rx_ns: int) -> None:
        """The device ACKed the pulse of ``frame_id``: leading edge at ``device_us`` (unwrapped)."""
        ...

    def on_photodiode(self, edge: int, device_us: int, count: int) -> None:
        """A photodiode edge (1 rising, 0 falling) at ``device_us``; ``count`` edges since boot."""
        ...

    def on_message(self, msg: m.Message) -> None:
        """INFO, CONFIG_ACK, HEARTBEAT, STOPPED or ERROR as received."""
        ...


class Link:
    """The conversation with one device over ``transport``; see the module docstring.

    Parameters
    ----------
    transport : Transport
        Unopened; the reader thread opens (and reopens) it.
    listener : LinkListener
    config : messages.Config
        Sent on every (re)connect.
    clock : object with ``now_ns()``
        Host monotonic clock.
    ping_interval_s, ack_timeout_ms, connect_timeout_s : float
        Clock-sync PING period; a pulse without ACK after ``ack_timeout_ms`` is NO_ACK;
        INFO wait per connect attempt.
    """

    def __init__(self, transport: Transport, listener: LinkListener, config: m.Config, clock,
                 ping_interval_s: float = 1.0, ack_timeout_ms: float = 500.0, connect_timeout_s: float = 3.0):
        self.transport, self.listener, self.config, self.clock = transport, listener, config, clock
        self.connect_timeout_s = connect_timeout_s
        self.ack_timeout_ns = int(ack_timeout_ms * 1e6)
        self.ping_interval_ns = int(ping_interval_s * 1e9)
        self.ledger = PulseLedger()
        self.clock_sync = ClockSync()
        self.counters = LinkCounters()
        self.decoder = FrameDecoder(synced=False)
        self.rx_seq = SeqTracker()
        self.unwrapper = Unwrapper32()
        #: pulses may be written (handshake done, not lost, not closing); read without the lock
        self.up = False
        #: the status a pulse gets while ``up`` is False
        self.down_status = PulseStatus.NO_DEVICE
        #: set while a handshake-complete link is held (for ``open(wait=True)``)
        self.connected = threading.Event()
        self.stopped = threading.Event()
        self.info: m.Info | None = None
        self.config_ack: m.ConfigAck | None = None
        self.last_heartbeat: m.Heartbeat | None = None
        self.last_error: Exception | None = None
        #: the latest PING/PONG exchanges (newest last)
        self.ping_samples: deque[PingSample] = deque(maxlen=64)
        self._generation = 0
        self._wlock = threading.Lock()
        self._seq = 0
        self._torn = False  # a write left part of a frame on the wire: the next write starts with 0x00
        self._write_error: Exception | None = None
        self._encoder = m.PulseEncoder()
        self._token = 0
        self._ping_h0: dict[int, int] = {}
        self._next_ping_ns = 0
        self._ping_request = -1  # token of a PING the next pulse write should carry
        self._ping_request_ns = 0
        self._last_pulse_ns = -(1 << 62)
        self._pd_last_count = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="vpigeon-sync-reader", daemon=True)
        self._thread.start()

    def close(self, stop_wait_s: float = 0.5) -> None:
        """No more pulses; STOP (wait up to ``stop_wait_s`` for STOPPED); end the thread; close the port.

        Pulses still open afterwards are CLOSED. Never raises on I/O.
        """
        with self._wlock:
            self.up, self.down_status = False, PulseStatus.CLOSED
        if self.connected.is_set():
            try:
                self.send(m.Stop())
                self.stopped.wait(stop_wait_s)
            except DisconnectedError:
                pass
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.transport.close()
        self.connected.clear()
        self.ledger.resolve_all(PulseStatus.CLOSED)

    @property
    def reader_native_id(self) -> int | None:
        """The reader thread's kernel thread id (to give it a scheduling policy), or None before start."""
        return self._thread.native_id if self._thread is not None else None

    # --- writing ----------------------------------------------------------------------
    def write_pulse(self, frame_id: int) -> PulseStatus:
        """Write the PULSE of ``frame_id`` now, from the calling thread; never waits, never raises on I/O.

        A PING the reader thread asked for rides in the same write, right behind the PULSE.
        """
        if not self.up:
            return self.down_status
        lock = self._wlock
        if not lock.acquire(False):
            return PulseStatus.CONTENDED
        try:
            if not self.up:
                return self.down_status
            ledger = self.ledger
            if ledger.full():
                return PulseStatus.QUEUE_FULL
            seq, token = self._seq, self._ping_request
            wire = self._encoder.pulse(seq, frame_id)
            if token >= 0:
                wire = self._encoder.with_ping((seq + 1) & 0xFF, token)
            t_ns = self.clock.now_ns()
            slot = ledger.publish(frame_id, seq, t_ns)
            n = self._write_nowait(wire)
            sent = n >= m.PulseEncoder.PULSE_BYTES
            ledger.complete(slot, sent)
            if n <= 0:
                return PulseStatus.DISCONNECTED if n < 0 else PulseStatus.WOULD_BLOCK
            self._last_pulse_ns = t_ns
            self._seq = (seq + 1) & 0xFF  # a torn frame's seq may have been seen
            if token >= 0 and n > m.PulseEncoder.PULSE_BYTES:
                self._seq = (seq + 2) & 0xFF
                self._ping_request = -1
                if n == len(wire):
                    self._ping_h0[token] = t_ns
                    self.counters.pings_with_pulse += 1
            if not sent:
                return PulseStatus.WOULD_BLOCK
            self.counters.pulses_sent += 1
            return PulseStatus.SENT
        finally:
            lock.release()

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
            self.up, self.down_status, self._write_error = False, PulseStatus.DISCONNECTED, exc
            return -1
        if 0 < n < len(wire):
            self._torn = True
            self.counters.pulse_writes_torn += 1
        return n

    def send(self, msg: m.Message) -> int:
        """Encode with the next ``seq`` and write all of it, waiting if need be (not for the loop thread).

        Returns the seq. Raises DisconnectedError.
        """
        with self._wlock:
            seq = self._seq
            wire = m.encode(msg, seq)
            if type(msg) is m.Ping:
                self._ping_h0[msg.token] = self.clock.now_ns()
                self.counters.pings_sent += 1
            if self._torn:
                self.transport.write(_DELIMITER)
                self._torn = False
            self.transport.write(wire)
            self._seq = (seq + 1) & 0xFF
            return seq

    def send_ping(self) -> None:
        """Send a PING now, from this thread (the connect burst, ``SyncClient.ping``)."""
        self._token = (self._token + 1) & 0xFFFFFFFF
        if len(self._ping_h0) > PINGS_OUTSTANDING:
            self._ping_h0.clear()  # PONGs lost long ago
        self._send_ping_token(self._token)

    def _send_ping_token(self, token: int) -> None:
        self.send(m.Ping(token))

    # --- the reader thread ------------------------------------------------------------
    def _run(self) -> None:
        backoff = 0.05
        while not self._stop.is_set():
            if not self.connected.is_set():
                if self._try_connect():
                    backoff = 0.05
                else:
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, 1.0)
                continue
            gen = self._generation
            try:
                self._read_once(READ_TIMEOUT_S)
                if self._write_error is not None:
                    raise self._write_error
                now = self.clock.now_ns()
                self.ledger.sweep(now, self.ack_timeout_ns)
                self._maybe_ping(now)
            except DisconnectedError as exc:
                self._lose(gen, exc)

    def _maybe_ping(self, now_ns: int) -> None:
        """When a PING is due: while pulses flow, ask the next pulse write to carry it; else send it now.

        The loop thread is then the only writer while it pulses, so its
        non-blocking lock never finds the reader holding it. A request no pulse
        has taken within ``PING_HANDOFF_NS`` (the loop stopped) is sent here.
        """
        if self._ping_request >= 0:
            if now_ns - self._ping_request_ns < PING_HANDOFF_NS:
                return
            with self._wlock:
                token, self._ping_request = self._ping_request, -1
            if token >= 0:
                self._send_ping_token(token)
            return
        if now_ns < self._next_ping_ns:
            return
        self._next_ping_ns = now_ns + self.ping_interval_ns
        self._token = (self._token + 1) & 0xFFFFFFFF
        if len(self._ping_h0) > PINGS_OUTSTANDING:
            self._ping_h0.clear()  # PONGs lost long ago
        if now_ns - self._last_pulse_ns < PING_HANDOFF_NS:
            self._ping_request_ns = now_ns
            self._ping_request = self._token
        else:
            self._send_ping_token(self._token)

    def _lose(self, generation: int, exc: Exception) -> None:
        """The link of ``generation`` failed: mark it down once, close the transport, resolve open pulses."""
        with self._wlock:
            if generation != self._generation:
                return
            self._generation += 1
            self.up = False
            if self.down_status is not PulseStatus.CLOSED:
                self.down_status = PulseStatus.DISCONNECTED
            self.connected.clear()
            self.counters.disconnects += 1
            self.last_error, self._write_error = exc, None
            self.transport.close()
            self.ledger.resolve_all(PulseStatus.DISCONNECTED)

    def _try_connect(self) -> bool:
        tr = self.transport
        try:
            tr.close()
            tr.open()
            self._handshake()
        except DeviceError as exc:
            self.last_error = exc
            if tr.is_open and not isinstance(exc, DisconnectedError):
                self.counters.handshake_failures += 1
                reset = getattr(tr, "reset", None)  # e.g. a wedged USB device
                if reset is not None:
                    try:
                        reset()
                    except DeviceError:
                        pass
            tr.close()
            return False
        with self._wlock:
            if self._stop.is_set() or self.down_status is PulseStatus.CLOSED:
                return True  # closing: connected for the STOP, but no pulses
            if self.counters.connects:
                self.counters.reconnects += 1
            self.counters.connects += 1
            self._next_ping_ns = self.clock.now_ns() + self.ping_interval_ns
            self.connected.set()
            self.up = True
        return True

    def _handshake(self) -> None:
        self.decoder.reset(synced=False)
        self.rx_seq.reset()
        self.unwrapper.reset()
        self.clock_sync.reset()
        self.info = self.config_ack = None
        self._ping_h0.clear()
        self._pd_last_count = -1
        self.stopped.clear()
        with self._wlock:
            self._torn, self._ping_request = False, -1
            self.transport.write(_DELIMITER)
        self._await(lambda: self.info, m.Hello(), self.connect_timeout_s, "INFO")
        if self.info.proto_version != m.PROTO_VERSION:
            raise DeviceError(
                f"device at {self.transport.url!r} speaks protocol version {self.info.proto_version}, "
                f"this host speaks {m.PROTO_VERSION}", hint="flash firmware_bridge/firmware or update vpigeon")
        self._await(lambda: self.config_ack, self.config, 1.0, "CONFIG_ACK")
        for _ in range(PING_BURST):
            pongs = self.counters.pongs
            self.send_ping()
            deadline = self.clock.now_ns() + 50_000_000
            while self.counters.pongs == pongs and self.clock.now_ns() < deadline:
                self._read_once(0.01)

    def _await(self, got, msg: m.Message, timeout_s: float, what: str) -> None:
        clock = self.clock
        deadline = clock.now_ns() + int(timeout_s * 1e9)
        next_send, partial = 0, -1
        while got() is None:
            now = clock.now_ns()
            if now > deadline or self._stop.is_set():
                raise DeviceError(f"no {what} from the device at {self.transport.url!r} within {timeout_s} s",
                                  hint="check the URL, baud rate and firmware (`vpigeon device ping --url URL`)")
            if now >= next_send or self.decoder.counters.partial != partial:
                partial = self.decoder.counters.partial
                self.send(msg)
                next_send = now + int(HELLO_RESEND_S * 1e9)
            self._read_once(0.02)

    def _read_once(self, timeout_s: float) -> None:
        data = self.transport.read(timeout_s)
        if not data:
            return
        rx_ns = self.clock.now_ns()
        for payload in self.decoder.feed(data):
            self._dispatch_payload(payload, rx_ns)

    def _dispatch_payload(self, payload: bytes, rx_ns: int) -> None:
        c = self.counters
        try:
            seq, msg = m.decode_payload(payload)
        except m.MessageError as exc:
            if exc.reason == "unknown_type":
                c.malformed_unknown_type += 1
            else:
                c.malformed_bad_length += 1
            return
        if m.is_host_to_device(msg.TYPE):
            c.wrong_direction += 1
            return
        fresh = self.rx_seq.observe(seq)
        c.seq_lost, c.seq_duplicates = self.rx_seq.lost, self.rx_seq.duplicates
        if fresh:
            getattr(self, _HANDLERS[type(msg)])(msg, rx_ns)

    # --- handlers -----------------------------------------------------------------------
    def _on_info(self, msg: m.Info, rx_ns: int) -> None:
        self.info = msg
        self.listener.on_message(msg)

    def _on_config_ack(self, msg: m.ConfigAck, rx_ns: int) -> None:
        if tuple(getattr(msg, f) for f in m.field_names(m.ConfigAck)) != tuple(
                getattr(self.config, f) for f in m.field_names(m.Config)):
            self.counters.config_mismatch += 1
        self.config_ack = msg
        self.listener.on_message(msg)

    def _on_ack(self, msg: m.Ack, rx_ns: int) -> None:
        device_us = self.unwrapper.unwrap(msg.t_us)
        pos = self.ledger.match_ack(msg.frame_id)
        if pos >= 0:  # the record first, then the count: whoever sees the count can drain the record
            self.listener.on_ack(self.ledger.frame_at(pos), device_us, rx_ns)
            self.ledger.resolve_ack(pos)

    def _on_pong(self, msg: m.Pong, rx_ns: int) -> None:
        h0 = self._ping_h0.pop(msg.token, None)
        t1, t2 = self.unwrapper.unwrap(msg.t_rx_us), self.unwrapper.unwrap(msg.t_tx_us)
        if h0 is None:
            self.counters.unexpected_pongs += 1
            return
        self.counters.pongs += 1
        sample = PingSample(h0, t1, t2, rx_ns)
        self.ping_samples.append(sample)
        self.clock_sync.add(sample)

    def _on_photodiode(self, msg: m.Photodiode, rx_ns: int) -> None:
        c = self.counters
        c.photodiode_events += 1
        if self._pd_last_count >= 0:
            c.photodiode_missed += (msg.count - self._pd_last_count - 1) % (1 << 32)
        self._pd_last_count = msg.count
        self.listener.on_photodiode(msg.edge, self.unwrapper.unwrap(msg.t_us), msg.count)

    def _on_heartbeat(self, msg: m.Heartbeat, rx_ns: int) -> None:
        self.unwrapper.unwrap(msg.t_us)
        self.counters.heartbeats += 1
        if msg.status & m.STATUS_HOST_TIMEOUT and not (
                self.last_heartbeat and self.last_heartbeat.status & m.STATUS_HOST_TIMEOUT):
            self.counters.device_host_timeouts += 1
        self.last_heartbeat = msg
        self.listener.on_message(msg)

    def _on_stopped(self, msg: m.Stopped, rx_ns: int) -> None:
        self.unwrapper.unwrap(msg.t_us)
        self.stopped.set()
        self.listener.on_message(msg)

    def _on_error(self, msg: m.Error, rx_ns: int) -> None:
        self.counters.device_errors += 1
        if msg.ref_type == m.Pulse.TYPE and msg.code in _REFUSED:
            self.ledger.on_refused(msg.ref_seq, _REFUSED[msg.code])
        self.listener.on_message(msg)


#: ERROR codes that refuse a PULSE -> the frame's later status
_REFUSED = {m.ErrorCode.BUSY: PulseStatus.BUSY, m.ErrorCode.BAD_ARG: PulseStatus.REJECTED}
_HANDLERS = {m.Info: "_on_info", m.ConfigAck: "_on_config_ack", m.Ack: "_on_ack", m.Pong: "_on_pong",
             m.Photodiode: "_on_photodiode", m.Heartbeat: "_on_heartbeat", m.Stopped: "_on_stopped",
             m.Error: "_on_error"}
