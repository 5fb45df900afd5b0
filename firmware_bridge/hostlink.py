"""The reader side of :class:`firmware_bridge.host.SyncClient`: connect, decode, dispatch, reconnect.

:class:`LinkReader` owns the link state. Its thread (re)connects with the
conversation of PROTOCOL.md section 7 (a lone ``0x00`` so the device's
receiver is in sync, HELLO until INFO, version check, CONFIG until
CONFIG_ACK, a burst of PINGs), then reads and dispatches replies until the
transport reports a disconnect, and starts over with a bounded back-off.
Writes from any thread go through :meth:`LinkReader.send`, which owns the
sender ``seq`` counter.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import asdict, dataclass

from firmware_bridge import messages as m
from firmware_bridge.clocksync import PingSample, Unwrapper32
from firmware_bridge.codec import FrameDecoder, SeqTracker
from firmware_bridge.transports import DisconnectedError
from vpigeon.errors import DeviceError

PING_BURST = 8
HELLO_RESEND_S = 0.2


@dataclass
class LinkCounters:
    """Link-level running totals (see :meth:`SyncClient.counters`)."""

    connects: int = 0
    reconnects: int = 0
    disconnects: int = 0
    handshake_failures: int = 0
    pulses_sent: int = 0
    pings_sent: int = 0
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


class LinkReader:
    """Link owner for one :class:`SyncClient` (``client``)."""

    def __init__(self, client, connect_timeout_s: float = 3.0):
        self.client = client
        self.connect_timeout_s = connect_timeout_s
        self.up = threading.Event()
        self.stopped = threading.Event()
        self.counters = LinkCounters()
        self.decoder = FrameDecoder(synced=False)
        self.rx_seq = SeqTracker()
        self.unwrapper = Unwrapper32()
        self.info: m.Info | None = None
        self.config_ack: m.ConfigAck | None = None
        self.last_heartbeat: m.Heartbeat | None = None
        self.last_error: Exception | None = None
        self.generation = 0
        self._wlock = threading.Lock()
        self._state_lock = threading.Lock()
        self._seq = 0
        self._token = 0
        self._ping_h0: dict[int, int] = {}
        self._pd_last_count = -1
        self._thread: threading.Thread | None = None
        #: the latest PING/PONG exchanges (newest last)
        self.ping_samples: deque[PingSample] = deque(maxlen=1000)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="vpigeon-sync-reader", daemon=True)
        self._thread.start()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join(5.0)

    # --- sending (any thread) ----------------------------------------------
    def send(self, msg: m.Message, pulse_frame_id: int | None = None) -> int:
        """Encode with the next ``seq`` and write; returns the seq. Raises DisconnectedError."""
        tr = self.client.transport
        with self._wlock:
            seq = self._seq
            self._seq = (seq + 1) & 0xFF
            wire = m.encode(msg, seq)
            now = self.client.clock.now_ns()
            if pulse_frame_id is not None:
                self.client.acks.sent(seq, pulse_frame_id, now)
                self.counters.pulses_sent += 1
            elif type(msg) is m.Ping:
                self._ping_h0[msg.token] = now
                self.counters.pings_sent += 1
            tr.write(wire)
            return seq

    def send_ping(self) -> None:
        self._token = (self._token + 1) & 0xFFFFFFFF
        if len(self._ping_h0) > 64:
            self._ping_h0.clear()  # PONGs lost long ago
        self.send(m.Ping(self._token))

    def lost(self, generation: int, exc: Exception) -> None:
        """The link of ``generation`` failed: mark it down once, close the transport."""
        with self._state_lock:
            if generation != self.generation or not self.up.is_set():
                return
            self.up.clear()
            self.generation += 1
            self.counters.disconnects += 1
            self.last_error = exc
        self.client.acks.disconnect()
        self.client.transport.close()

    # --- the reader thread -------------------------------------------------
    def _run(self) -> None:
        backoff = 0.05
        stop = self.client._stop
        while not stop.is_set():
            if not self.up.is_set():
                if self._try_connect():
                    backoff = 0.05
                else:
                    stop.wait(backoff)
                    backoff = min(backoff * 2, 1.0)
                continue
            gen = self.generation
            try:
                self._read_once(0.05)
            except DisconnectedError as exc:
                self.lost(gen, exc)
                continue
            self.client.acks.sweep(self.client.clock.now_ns())

    def _try_connect(self) -> bool:
        tr = self.client.transport
        started_ns = self.client.clock.now_ns()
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
        with self._state_lock:
            if self.counters.connects:
                self.counters.reconnects += 1
            self.counters.connects += 1
            self.client._on_link_up(started_ns)
            self.up.set()
        return True

    def _handshake(self) -> None:
        self.decoder.reset(synced=False)
        self.rx_seq.reset()
        self.unwrapper.reset()
        self.client.clock_sync.reset()
        self.info = self.config_ack = None
        self._ping_h0.clear()
        self._pd_last_count = -1
        self.stopped.clear()
        self.client.transport.write(b"\x00")
        self._await(lambda: self.info, m.Hello(), self.connect_timeout_s, "INFO")
        if self.info.proto_version != m.PROTO_VERSION:
            raise DeviceError(
                f"device at {self.client.transport.url!r} speaks protocol version {self.info.proto_version}, "
                f"this host speaks {m.PROTO_VERSION}", hint="flash firmware_bridge/firmware or update vpigeon")
        self._await(lambda: self.config_ack, self.client.config, 1.0, "CONFIG_ACK")
        for _ in range(PING_BURST):
            pongs = self.counters.pongs
            self.send_ping()
            deadline = self.client.clock.now_ns() + 50_000_000
            while self.counters.pongs == pongs and self.client.clock.now_ns() < deadline:
                self._read_once(0.01)

    def _await(self, got, msg: m.Message, timeout_s: float, what: str) -> None:
        clock = self.client.clock
        deadline = clock.now_ns() + int(timeout_s * 1e9)
        next_send, partial = 0, -1
        while got() is None:
            now = clock.now_ns()
            if now > deadline or self.client._stop.is_set():
                raise DeviceError(f"no {what} from the device at {self.client.transport.url!r} within {timeout_s} s",
                                  hint="check the URL, baud rate and firmware (`vpigeon device ping --url URL`)")
            if now >= next_send or self.decoder.counters.partial != partial:
                partial = self.decoder.counters.partial
                self.send(msg)
                next_send = now + int(HELLO_RESEND_S * 1e9)
            self._read_once(0.02)

    def _read_once(self, timeout_s: float) -> None:
        data = self.client.transport.read(timeout_s)
        if not data:
            return
        rx_ns = self.client.clock.now_ns()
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

    # --- handlers ----------------------------------------------------------
    def _on_info(self, msg: m.Info, rx_ns: int) -> None:
        self.info = msg
        self.client._on_event(msg)

    def _on_config_ack(self, msg: m.ConfigAck, rx_ns: int) -> None:
        if tuple(getattr(msg, f) for f in m.field_names(m.ConfigAck)) != tuple(
                getattr(self.client.config, f) for f in m.field_names(m.Config)):
            self.counters.config_mismatch += 1
        self.config_ack = msg
        self.client._on_event(msg)

    def _on_ack(self, msg: m.Ack, rx_ns: int) -> None:
        self.client._on_ack(msg, self.unwrapper.unwrap(msg.t_us), rx_ns)

    def _on_pong(self, msg: m.Pong, rx_ns: int) -> None:
        h0 = self._ping_h0.pop(msg.token, None)
        t1, t2 = self.unwrapper.unwrap(msg.t_rx_us), self.unwrapper.unwrap(msg.t_tx_us)
        if h0 is None:
            self.counters.unexpected_pongs += 1
            return
        self.counters.pongs += 1
        sample = PingSample(h0, t1, t2, rx_ns)
        self.ping_samples.append(sample)
        self.client.clock_sync.add(sample)

    def _on_photodiode(self, msg: m.Photodiode, rx_ns: int) -> None:
        c = self.counters
        c.photodiode_events += 1
        if self._pd_last_count >= 0:
            c.photodiode_missed += (msg.count - self._pd_last_count - 1) % (1 << 32)
        self._pd_last_count = msg.count
        self.client._on_photodiode(msg, self.unwrapper.unwrap(msg.t_us))

    def _on_heartbeat(self, msg: m.Heartbeat, rx_ns: int) -> None:
        self.unwrapper.unwrap(msg.t_us)
        self.counters.heartbeats += 1
        if msg.status & m.STATUS_HOST_TIMEOUT and not (
                self.last_heartbeat and self.last_heartbeat.status & m.STATUS_HOST_TIMEOUT):
            self.counters.device_host_timeouts += 1
        self.last_heartbeat = msg
        self.client._on_event(msg)

    def _on_stopped(self, msg: m.Stopped, rx_ns: int) -> None:
        self.unwrapper.unwrap(msg.t_us)
        self.stopped.set()
        self.client._on_event(msg)

    def _on_error(self, msg: m.Error, rx_ns: int) -> None:
        self.counters.device_errors += 1
        self.client._on_error(msg)


_HANDLERS = {m.Info: "_on_info", m.ConfigAck: "_on_config_ack", m.Ack: "_on_ack", m.Pong: "_on_pong",
             m.Photodiode: "_on_photodiode", m.Heartbeat: "_on_heartbeat", m.Stopped: "_on_stopped",
             m.Error: "_on_error"}
