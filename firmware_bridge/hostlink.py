"""The link to one sync device: the conversation and the reader thread.

:class:`Link` owns the transport and everything said on it. Its reader
thread (re)connects with the conversation of PROTOCOL.md section 7 (a lone
``0x00`` so the device's receiver is in sync, HELLO until INFO, version
check, CONFIG until CONFIG_ACK, a burst of PINGs), then reads and dispatches
replies, and starts over (bounded back-off) when the transport fails or the
device falls silent for the liveness timeout. A device that rebooted with
the port open (a HEARTBEAT without the configured bit, its clock going back
or jumping ahead, an unsolicited INFO, a pulse refused NOT_CONFIGURED) gets
the conversation again on the open port: CONFIG re-sent, clock sync from a
new epoch. It resolves every pulse written (the :class:`~firmware_bridge.
pulses.PulseLedger`) and reports to its owner only through the
:class:`~firmware_bridge.linkevents.LinkListener` callbacks -- the one seam
between the link and :class:`firmware_bridge.host.SyncClient`. All writes go
through its :class:`~firmware_bridge.portwriter.PortWriter`.
"""

from __future__ import annotations

import threading

from firmware_bridge import messages as m
from firmware_bridge.acks import AckHandler
from firmware_bridge.clocksync import ClockSync, Unwrapper32
from firmware_bridge.codec import FrameDecoder, SeqTracker
from firmware_bridge.linkevents import LinkCounters, LinkEvent, LinkEventKind, LinkListener
from firmware_bridge.portwriter import PortWriter
from firmware_bridge.pulses import PulseLedger, PulseStatus
from firmware_bridge.replies import ReplyHandler
from firmware_bridge.transports import DisconnectedError, Transport
from vpigeon.errors import DeviceError

PING_BURST = 8
HELLO_RESEND_S = 0.2
#: the reader thread's read timeout: the cadence of ACK-timeout sweeps and PING checks
READ_TIMEOUT_S = 0.05
#: the read timeout while a PING is due within READ_TIMEOUT_S
PING_POLL_S = 0.005


def read_timeout_s(ping_due_s: float, liveness_left_ns: int | None) -> float:
    """The reader's next read timeout, s: short while a PING or the liveness deadline is near.

    Two values only (a serial port's timeout change is a tcsetattr): a PING is at
    most ``PING_POLL_S`` late, and a silent device is declared down at most
    ``PING_POLL_S`` after its liveness deadline (with ``READ_TIMEOUT_S`` alone, up
    to 50 ms after: a 324 ms hang against a 300 ms liveness went unnoticed).

    Parameters
    ----------
    ping_due_s : float
        Seconds until the next PING is due (<= 0: due now).
    liveness_left_ns : int or None
        Nanoseconds until the device has been silent for the liveness timeout;
        None when liveness is not checked.
    """
    near = ping_due_s < READ_TIMEOUT_S or (liveness_left_ns is not None
                                          and liveness_left_ns < READ_TIMEOUT_S * 1e9)
    return PING_POLL_S if near else READ_TIMEOUT_S


class DeviceSilentError(DisconnectedError):
    """Nothing valid arrived from the device for the liveness timeout (a hung device, a dead link)."""

    default_hint = "the host reconnects when the device answers again; check the device and its cable"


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
    liveness_timeout_ms : float or None
        Nothing valid from the device for this long: the link is down (0 = never). Default:
        three heartbeat intervals of ``config`` (three PING intervals without heartbeats).
    max_pulse_delay_ms : float
        PULSE_BY deadline: the device emits a pulse only while it is at most this late.
    """

    def __init__(self, transport: Transport, listener: LinkListener, config: m.Config, clock,
                 ping_interval_s: float = 1.0, ack_timeout_ms: float = 500.0, connect_timeout_s: float = 3.0,
                 liveness_timeout_ms: float | None = None, max_pulse_delay_ms: float = 4.0):
        self.transport, self.listener, self.config, self.clock = transport, listener, config, clock
        self.connect_timeout_s = connect_timeout_s
        self.ack_timeout_ns = int(ack_timeout_ms * 1e6)
        if liveness_timeout_ms is None:
            liveness_timeout_ms = 3 * (config.heartbeat_ms or ping_interval_s * 1000)
        self.liveness_ns = int(liveness_timeout_ms * 1e6)
        self.ledger = PulseLedger()
        self.clock_sync = ClockSync()
        self.counters = LinkCounters()
        self.writer = PortWriter(transport, clock, self.clock_sync, self.ledger, self.counters,
                                 int(ping_interval_s * 1e9), int(max_pulse_delay_ms * 1000))
        self.decoder = FrameDecoder(synced=False)
        self.rx_seq = SeqTracker()
        self.unwrapper = Unwrapper32()
        #: turns ACK / ACK_MASK into resolved pulses and ACK records (firmware_bridge.acks)
        self.acks = AckHandler(self.ledger, self.unwrapper, self.clock_sync, self.counters, listener)
        #: every other reply: INFO, CONFIG_ACK, PONG, HEARTBEAT, ... (firmware_bridge.replies)
        self.replies = ReplyHandler(config, self.ledger, self.writer, self.unwrapper, self.clock_sync,
                                    self.counters, listener, clock)
        #: set while a handshake-complete link is held (for ``open(wait=True)``)
        self.connected = threading.Event()
        self.last_error: Exception | None = None
        self._generation = 0
        self._last_rx_ns = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def info(self) -> m.Info | None:
        """The connected device's INFO (None before the first)."""
        return self.replies.info

    @property
    def config_ack(self) -> m.ConfigAck | None:
        return self.replies.config_ack

    @property
    def last_heartbeat(self) -> m.Heartbeat | None:
        return self.replies.last_heartbeat

    @property
    def stopped(self) -> threading.Event:
        """Set when the device said STOPPED."""
        return self.replies.stopped

    @property
    def ping_samples(self):
        """The latest PING/PONG exchanges (newest last)."""
        return self.replies.ping_samples

    @property
    def up(self) -> bool:
        """Pulses may be written now."""
        return self.writer.up

    @property
    def reader_native_id(self) -> int | None:
        """The reader thread's kernel thread id (to give it a scheduling policy), or None before start."""
        return self._thread.native_id if self._thread is not None else None

    # --- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="vpigeon-sync-reader", daemon=True)
        self._thread.start()

    def close(self, stop_wait_s: float = 0.5) -> None:
        """No more pulses; STOP (wait up to ``stop_wait_s`` for STOPPED); end the thread; close the port.

        Pulses still open afterwards are CLOSED. Never raises on I/O.
        """
        w = self.writer
        with w.lock:
            w.up, w.down_status = False, PulseStatus.CLOSED
        if self.connected.is_set():
            try:
                w.send(m.Stop())
                self.stopped.wait(stop_wait_s)
            except DisconnectedError:
                pass
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.transport.close()
        self.connected.clear()
        self.ledger.resolve_all(PulseStatus.CLOSED)

    def send_ping(self) -> None:
        self.writer.send_ping()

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
                self._serve_once(gen)
            except DisconnectedError as exc:
                self._lose(gen, exc, PulseStatus.DISCONNECTED, LinkEventKind.DISCONNECT)

    def _serve_once(self, gen: int) -> None:
        now = self.clock.now_ns()
        left_ns = self._last_rx_ns + self.liveness_ns - now if self.liveness_ns else None
        got = self._read_once(read_timeout_s(self.writer.ping_due_in_s(now), left_ns))
        if self.writer.write_error is not None:
            raise self.writer.write_error
        now = self.clock.now_ns()
        if self.replies.reboot is not None:
            self._resync(gen, now)
            return
        if not got and self.liveness_ns and now - self._last_rx_ns > self.liveness_ns:
            # nothing is waiting to be read either: the device, not this thread, was silent
            silent = DeviceSilentError(f"nothing from the device at {self.transport.url!r} for "
                                       f"{(now - self._last_rx_ns) / 1e6:.0f} ms (liveness {self.liveness_ns / 1e6:.0f} ms)")
            self._lose(gen, silent, PulseStatus.LINK_TIMEOUT, LinkEventKind.TIMEOUT)
            return
        self.ledger.sweep(now, self.ack_timeout_ns)
        self.writer.maybe_ping(now)

    def _first_affected(self) -> int:
        """First frame an event affects: the oldest open pulse, else the one after the last asked."""
        oldest = self.ledger.oldest_open_frame()
        if oldest >= 0:
            return oldest
        last = self.writer.last_frame_asked
        return last + 1 if last >= 0 else -1

    def _event(self, kind: LinkEventKind, first_frame_id: int, detail: str) -> None:
        self.listener.on_link_event(LinkEvent(kind, first_frame_id, self.clock.now_ns(), detail))

    def _take_down(self, status: PulseStatus) -> tuple[int, int]:
        """(lock held) No more pulses; open ones get ``status``. Returns (first affected frame, resolved)."""
        w = self.writer
        w.up = False
        if w.down_status is not PulseStatus.CLOSED:
            w.down_status = PulseStatus.DISCONNECTED
        first = self._first_affected()
        return first, self.ledger.resolve_all(status)

    def _lose(self, generation: int, exc: Exception, status: PulseStatus, kind: LinkEventKind) -> None:
        """The link of ``generation`` failed: mark it down once, close the transport, resolve open pulses."""
        with self.writer.lock:
            if generation != self._generation:
                return
            self._generation += 1
            self.connected.clear()
            self.counters.disconnects += 1
            if kind is LinkEventKind.TIMEOUT:
                self.counters.link_timeouts += 1
            self.last_error = exc
            self.transport.close()
            first, n = self._take_down(status)
        self._event(kind, first, f"{exc}; {n} pulses {status.name.lower()}")

    def _resync(self, gen: int, now_ns: int) -> None:
        """The device rebooted with the port open: the conversation again on the open port."""
        reason, self.replies.reboot = self.replies.reboot, None
        with self.writer.lock:
            self.counters.reboots += 1
            first, n = self._take_down(PulseStatus.REBOOTED)
        self._event(LinkEventKind.REBOOT, first, f"{reason}; {n} pulses rebooted")
        try:
            self._handshake()
        except DeviceError as exc:  # gone, or it answers but not the conversation: start over from the port
            self._lose(gen, exc, PulseStatus.DISCONNECTED, LinkEventKind.DISCONNECT)
            return
        self._go_up()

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
        if self.counters.connects:
            self.counters.reconnects += 1
        self.counters.connects += 1
        self.connected.set()
        self._go_up()
        return True

    def _go_up(self) -> None:
        w = self.writer
        with w.lock:
            if self._stop.is_set() or w.down_status is PulseStatus.CLOSED:
                return  # closing: connected for the STOP, but no pulses
            w.new_connection(self.clock.now_ns())
            w.deadlines = (self.info.fw_major, self.info.fw_minor) >= m.PULSE_BY_SINCE
            self.ledger.new_connection()
            w.up = True
            first = self._first_affected()
        info = self.info
        self._event(LinkEventKind.CONNECT, first, f"{self.transport.url} firmware "
                    f"{info.fw_major}.{info.fw_minor}.{info.fw_patch} device 0x{info.device_id:08x}")

    def _handshake(self) -> None:
        self.decoder.reset(synced=False)
        self.rx_seq.reset()
        self.unwrapper.reset()
        self.clock_sync.reset()
        previous = self.replies.new_conversation()
        with self.writer.lock:
            self.writer.new_connection(self.clock.now_ns())
            self.transport.write(b"\x00")
        self._await(lambda: self.info, m.Hello(), self.connect_timeout_s, "INFO")
        if previous is None or previous.device_id != self.info.device_id:
            self.clock_sync.forget_rate()  # another device: the last connection's clock rate is not its
        if self.info.proto_version != m.PROTO_VERSION:
            raise DeviceError(
                f"device at {self.transport.url!r} speaks protocol version {self.info.proto_version}, "
                f"this host speaks {m.PROTO_VERSION}", hint="flash firmware_bridge/firmware or update vpigeon")
        self._await(lambda: self.config_ack, self.config, 1.0, "CONFIG_ACK")
        for _ in range(PING_BURST):
            pongs = self.counters.pongs
            self.writer.send_ping()
            deadline = self.clock.now_ns() + 50_000_000
            while self.counters.pongs == pongs and self.clock.now_ns() < deadline:
                self._read_once(0.01)
        self.replies.reboot = None  # what the handshake itself provoked (INFO, heartbeats before CONFIG)
        self._last_rx_ns = self.clock.now_ns()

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
                self.writer.send(msg)
                next_send = now + int(HELLO_RESEND_S * 1e9)
            self._read_once(0.02)

    def _read_once(self, timeout_s: float) -> bool:
        """Read and dispatch what arrives within ``timeout_s``; True when a good frame came."""
        data = self.transport.read(timeout_s)
        if not data:
            return False
        rx_ns = self.clock.now_ns()
        payloads = self.decoder.feed(data)
        for payload in payloads:
            self._dispatch_payload(payload, rx_ns)
        if payloads:
            self._last_rx_ns = rx_ns
        return bool(payloads)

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
        if not fresh:
            return
        if type(msg) is m.AckMask:
            self.acks.on_ack_mask(msg, rx_ns)
        elif type(msg) is m.Ack:
            self.acks.on_ack(msg, rx_ns)
        else:
            self.replies.dispatch(msg, rx_ns)
