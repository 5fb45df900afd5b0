"""The behaviour of the sync device (PROTOCOL.md sections 1, 4, 5, 7) in Python.

:class:`SimDevice` is the device side of the real protocol: bytes go in
through :meth:`SimDevice.receive` (decoded by the same
:class:`~firmware_bridge.codec.FrameDecoder` the host uses), wire bytes come
out of :meth:`SimDevice.step`. It keeps its own microsecond clock, with an
offset and a drift relative to host time, and it schedules pulses, ACKs,
PONGs, HEARTBEATs, barcodes and the PHOTODIODE edges of a simulated display.
It has no threads and no I/O; :class:`firmware_bridge.transports.sim.
SimTransport` drives it in time and adds link faults.

All times passed in are host monotonic ns; device times are µs (64-bit
internally, the low 32 bits go on the wire).
"""

from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

from firmware_bridge import messages as m
from firmware_bridge.codec import FrameDecoder

U32 = 0xFFFFFFFF
E = m.ErrorCode
PULSE_QUEUE_DEPTH = 4
PULSE_GAP_US = 10
PULSE_MIN_US, PULSE_MAX_US = 10, 60000
#: time from a PULSE's delimiter to the leading edge the device schedules, µs
EDGE_LEAD_US = 20
#: pulses kept in :attr:`SimDevice.pin_log` (the newest; 8.5 s at 120 Hz); ``pulses_emitted`` counts all
PIN_LOG_PULSES = 1024


@dataclass
class SimDeviceParams:
    """Knobs of a simulated device (all optional; defaults are a healthy device).

    Attributes
    ----------
    offset_us : int
        Device clock at boot, µs (large by default so the host must map it).
    drift_ppm : float
        Device clock rate error, parts per million (positive = fast).
    slow_us : int
        Processing time per received message, µs (a slow device).
    rx_queue_frames : int
        Received messages the device buffers before it stops accepting bytes.
    display_latency_us, display_jitter_us : int
        Simulated display: present() to photodiode edge, mean and std dev, µs.
    device_id : int
        Reported in INFO.
    seed : int
        Seed of the device's random numbers (display jitter).
    """

    offset_us: int = 4_000_000_000
    drift_ppm: float = 0.0
    slow_us: int = 0
    rx_queue_frames: int = 8
    display_latency_us: int = 8000
    display_jitter_us: int = 0
    device_id: int = 0x5EED0001
    seed: int = 0


class PinPulse(NamedTuple):
    """One pulse (or barcode bit) the device drove on its sync output, device µs."""

    frame_id: int  # -1 for barcode bits
    start_us: int
    end_us: int


class SimDevice:
    """A virtual sync device speaking protocol version 1.

    Parameters
    ----------
    params : SimDeviceParams
    boot_host_ns : int
        Host monotonic time at which the device boots.
    """

    FW_VERSION = (0, 3, 1)

    def __init__(self, params: SimDeviceParams, boot_host_ns: int):
        self.params = params
        self._rng = random.Random(params.seed)
        #: the newest pulses driven on the sync output (for tests: compare to ACK times); bounded
        self.pin_log: deque[PinPulse] = deque(maxlen=PIN_LOG_PULSES)
        self.boots = 0
        self.reboot(boot_host_ns)

    # --- clock -----------------------------------------------------------
    def device_us(self, host_ns: int) -> int:
        """Device time (64-bit µs) at host time ``host_ns``."""
        elapsed_ns = host_ns - self._boot_ns
        return self.params.offset_us + int(elapsed_ns * (1.0 + self.params.drift_ppm * 1e-6)) // 1000

    def host_ns_at(self, device_us: int) -> int:
        """Host time at which the device clock reads ``device_us``."""
        elapsed_ns = (device_us - self.params.offset_us) * 1000
        return self._boot_ns + int(elapsed_ns / (1.0 + self.params.drift_ppm * 1e-6))

    # --- lifecycle -------------------------------------------------------
    def reboot(self, host_ns: int) -> None:
        """Power-on state: defaults, counters zero, receiver unsynced."""
        self._boot_ns = host_ns
        self.boots += 1
        self.config = m.Config()
        self.configured = False
        self.stopped = False
        self.host_timeout_seen = False
        self._decoder = FrameDecoder(synced=False)
        self._backlog: deque[tuple[int, bytes]] = deque()
        self._busy_until_ns = host_ns
        self._seq = 0
        self._pulses: deque[PinPulse] = deque()
        self.pulses_emitted = 0
        self._fired = (-1, 0, 0)  # the latest pulse ACKed: u32 frame id (-1: none since boot), its mask, t_us
        self._last_ack_mask: m.AckMask | None = None  # repeated after a HEARTBEAT while pulses arrive
        self._pulse_since_heartbeat = False
        self.pulses_late = 0
        self.rx_frames = 0
        self.rx_msg_errors = 0
        self.tx_dropped = 0
        self.photodiode_count = 0
        self._patch_on = False
        self._edges: deque[tuple[int, int]] = deque()  # (host_ns, edge)
        self._last_rx_ns = host_ns
        self._next_heartbeat_us = self.device_us(host_ns)  # one HEARTBEAT at boot (status 0: rebooted)
        self._next_barcode_us: int | None = None
        self._last_error_ns = -(10**18)
        self._overrun = False
        self.hung_until_ns = host_ns
        self._out: list[tuple[int, bytes]] = []

    def hang(self, host_ns: int, duration_ns: int) -> None:
        """The main loop stalls from ``host_ns`` for ``duration_ns``: nothing is handled or sent meanwhile
        (no ACK, no HEARTBEAT); bytes keep arriving in the receive buffer and are handled afterwards."""
        until_ns = host_ns + duration_ns
        self._busy_until_ns = max(self._busy_until_ns, until_ns)
        if self.config.heartbeat_ms:
            period_us = self.config.heartbeat_ms * 1000
            self._next_heartbeat_us = max(self._next_heartbeat_us, self.device_us(until_ns) + period_us)
        self.hung_until_ns = until_ns

    # --- input -----------------------------------------------------------
    def rx_space(self) -> int:
        """Messages the device can still buffer (0 = a writer should wait)."""
        return self.params.rx_queue_frames - len(self._backlog)

    def receive(self, data: bytes, host_ns: int) -> None:
        """Bytes arrive on the UART at ``host_ns``; complete frames join the backlog."""
        c = self._decoder.counters
        before = (c.crc_errors, c.cobs_errors + c.short_frames, c.overruns)
        for payload in self._decoder.feed(data):
            if len(self._backlog) >= self.params.rx_queue_frames:
                self._overrun = True  # the frame is lost on the floor (status bit 5)
                continue
            self._backlog.append((host_ns, payload))
        after = (c.crc_errors, c.cobs_errors + c.short_frames, c.overruns)
        for code, was, now in zip((E.BAD_CRC, E.BAD_LENGTH, E.OVERRUN), before, after):
            if now > was:
                self._queue_error(code, 0, 0, host_ns)

    @property
    def rx_overrun(self) -> bool:
        """A received frame was lost because the buffer was full (HEARTBEAT status bit 5)."""
        return self._overrun

    @property
    def rx_errors(self) -> int:
        """Frames discarded: CRC, COBS, length, unknown type (HEARTBEAT.rx_errors)."""
        return self._decoder.counters.discarded + self.rx_msg_errors

    def present(self, patch_on: bool, host_ns: int) -> None:
        """The display shows a frame at ``host_ns`` with the photodiode patch on or off.

        A change of patch state makes a photodiode edge after the display
        latency (plus Gaussian jitter).
        """
        if patch_on == self._patch_on:
            return
        self._patch_on = patch_on
        p = self.params
        delay_us = p.display_latency_us + (self._rng.gauss(0.0, p.display_jitter_us) if p.display_jitter_us else 0)
        self._edges.append((host_ns + int(max(delay_us, 0.0) * 1000), 1 if patch_on else 0))

    # --- output ----------------------------------------------------------
    def step(self, host_ns: int) -> list[tuple[int, bytes]]:
        """Do all work due by ``host_ns``; return ``[(emit_host_ns, wire bytes), ...]``."""
        if host_ns < self.hung_until_ns:
            return []
        self._process_backlog(host_ns)
        self._emit_edges(host_ns)
        self._emit_heartbeats(host_ns)
        self._check_host_timeout(host_ns)
        self._maybe_barcode(host_ns)
        out, self._out = self._out, []
        return out

    def next_deadline_ns(self) -> int:
        """Host time of the next thing the device will do by itself."""
        candidates = [self.host_ns_at(self._next_heartbeat_us)] if self.config.heartbeat_ms else []
        if self._backlog:
            candidates.append(max(self._backlog[0][0], self._busy_until_ns) + self.params.slow_us * 1000)
        if self._edges:
            candidates.append(self._edges[0][0])
        if self.config.host_timeout_ms and not self.stopped:
            candidates.append(self._last_rx_ns + self.config.host_timeout_ms * 1_000_000)
        return min(candidates) if candidates else self._boot_ns + 10**12

    def _send(self, message: m.Message, host_ns: int) -> None:
        self._out.append((host_ns, m.encode(message, self._seq)))
        self._seq = (self._seq + 1) & 0xFF

    def _queue_error(self, code: int, ref_type: int, ref_seq: int, host_ns: int) -> None:
        if host_ns - self._last_error_ns < 100_000_000:  # rate limit: 10 ERRORs per second
            return
        self._last_error_ns = host_ns
        self._send(m.Error(code, ref_type, ref_seq), host_ns)

    def _process_backlog(self, host_ns: int) -> None:
        slow_ns = self.params.slow_us * 1000
        while self._backlog:
            arrived_ns, payload = self._backlog[0]
            done_ns = max(arrived_ns, self._busy_until_ns) + slow_ns
            if done_ns > host_ns:
                return
            self._backlog.popleft()
            self._busy_until_ns = done_ns
            self._handle(payload, arrived_ns, done_ns)

    def _handle(self, payload: bytes, arrived_ns: int, now_ns: int) -> None:
        try:
            seq, msg = m.decode_payload(payload)
        except m.MessageError as exc:
            self.rx_msg_errors += 1
            code = E.UNKNOWN_TYPE if exc.reason == "unknown_type" else E.BAD_LENGTH
            self._queue_error(code, payload[0], payload[1], now_ns)
            return
        if not m.is_host_to_device(msg.TYPE):
            self.rx_msg_errors += 1
            self._queue_error(E.UNKNOWN_TYPE, msg.TYPE, seq, now_ns)
            return
        self.rx_frames += 1
        self._last_rx_ns = now_ns
        handler = getattr(self, f"_on_{type(msg).__name__.lower()}")
        handler(msg, seq, arrived_ns, now_ns)

    def _on_hello(self, msg, seq, arrived_ns, now_ns):
        v = self.FW_VERSION
        self._send(m.Info(m.PROTO_VERSION, v[0], v[1], v[2], self.params.device_id, 16_000_000, 1_000_000), now_ns)

    def _on_config(self, msg: m.Config, seq, arrived_ns, now_ns):
        if not PULSE_MIN_US <= msg.pulse_width_us <= PULSE_MAX_US or msg.polarity > 1:
            self._queue_error(E.BAD_ARG, msg.TYPE, seq, now_ns)
            return
        self.config, self.configured, self.stopped = msg, True, False
        now_us = self.device_us(now_ns)
        self._next_heartbeat_us = now_us + msg.heartbeat_ms * 1000
        self._next_barcode_us = now_us + msg.barcode_interval_s * 1_000_000 if msg.barcode_interval_s else None
        self._send(m.ConfigAck(*(getattr(msg, f) for f in m.field_names(m.Config))), now_ns)

    def _on_ping(self, msg: m.Ping, seq, arrived_ns, now_ns):
        t_rx = self.device_us(arrived_ns) & U32
        self._send(m.Pong(msg.token, t_rx, self.device_us(now_ns) & U32), now_ns)

    def _on_stop(self, msg, seq, arrived_ns, now_ns):
        self._pulses.clear()
        self._next_barcode_us = None
        self.stopped = True
        self._send(m.Stopped(self.device_us(now_ns) & U32), now_ns)

    def _on_pulse(self, msg: m.Pulse, seq, arrived_ns, now_ns):
        self._pulse(msg, seq, msg.width_us, None, now_ns)

    def _on_pulseby(self, msg: m.PulseBy, seq, arrived_ns, now_ns):
        self._pulse(msg, seq, 0, msg.deadline_us, now_ns)

    def _pulse(self, msg, seq: int, width_us: int, deadline_us: int | None, now_ns: int) -> None:
        """Schedule and ACK a frame pulse, or refuse it with one ERROR (never rate limited) and the latest ACK_MASK."""
        self._pulse_since_heartbeat = True
        width = width_us or self.config.pulse_width_us
        now_us = self.device_us(now_ns)
        while self._pulses and self._pulses[0].end_us <= now_us:
            self._pulses.popleft()
        start = now_us + EDGE_LEAD_US
        if self._pulses:
            start = max(start, self._pulses[-1].end_us + PULSE_GAP_US)
        if deadline_us is not None and not self.configured:
            code = E.NOT_CONFIGURED  # a deadline is in the clock the host synced to after CONFIG
        elif not PULSE_MIN_US <= width <= PULSE_MAX_US:
            code = E.BAD_ARG
        elif len(self._pulses) > PULSE_QUEUE_DEPTH:  # one active + 4 queued
            code = E.BUSY
        elif deadline_us is not None and ((start - deadline_us + (1 << 31)) & U32) - (1 << 31) > 0:
            code = E.LATE
            self.pulses_late += 1
        else:
            code = 0
        if code:
            self._send(m.Error(code, msg.TYPE, seq), now_ns)
            if self._last_ack_mask is not None:  # 0.3.1: a run of refusals still reports the latest edges
                self._send(self._last_ack_mask, now_ns)
            return
        self.stopped = False
        pulse = PinPulse(msg.frame_id, start, start + width)
        self._pulses.append(pulse)
        self.pin_log.append(pulse)
        self.pulses_emitted += 1
        self._send(self._ack_mask(msg.frame_id, start & U32), now_ns)

    def _ack_mask(self, frame_id: int, t_us: int) -> m.AckMask:
        """The ACK_MASK of a pulse whose edge is at ``t_us``, and the history it joins (firmware 0.3)."""
        prev_frame, prev_mask, prev_t_us = self._fired
        mask = m.fired_mask_after(prev_frame, prev_mask, frame_id)
        self._fired = (frame_id, mask, t_us)
        self._last_ack_mask = m.AckMask(frame_id, t_us, prev_t_us if mask else 0, mask)
        return self._last_ack_mask

    def _emit_edges(self, host_ns: int) -> None:
        while self._edges and self._edges[0][0] <= host_ns:
            edge_ns, edge = self._edges.popleft()
            self.photodiode_count += 1
            self._send(m.Photodiode(edge, self.device_us(edge_ns) & U32, self.photodiode_count & U32), edge_ns)

    def _status(self, now_us: int) -> int:
        s = m.STATUS_CONFIGURED if self.configured else 0
        if self._pulses and self._pulses[0].start_us <= now_us < self._pulses[-1].end_us:
            s |= m.STATUS_PULSE_ACTIVE
        if self.stopped:
            s |= m.STATUS_STOPPED
        if self.host_timeout_seen:
            s |= m.STATUS_HOST_TIMEOUT
        if self._overrun:
            s |= m.STATUS_RX_OVERRUN
        return s

    def _emit_heartbeats(self, host_ns: int) -> None:
        if not self.config.heartbeat_ms:
            return
        now_us = self.device_us(host_ns)
        while self._next_heartbeat_us <= now_us:
            t = self._next_heartbeat_us
            hb = m.Heartbeat(t & U32, self._status(t), self.pulses_emitted & U32, self.rx_frames & U32,
                             min(self.rx_errors, 0xFFFF), min(self.tx_dropped, 0xFFFF))
            self._send(hb, self.host_ns_at(t))
            if self._pulse_since_heartbeat and self._last_ack_mask is not None:
                self._send(self._last_ack_mask, self.host_ns_at(t))  # a run of refusals sends no ACK_MASK
            self._pulse_since_heartbeat = False
            self._next_heartbeat_us += self.config.heartbeat_ms * 1000

    def _check_host_timeout(self, host_ns: int) -> None:
        timeout_ns = self.config.host_timeout_ms * 1_000_000
        if timeout_ns and not self.stopped and host_ns - self._last_rx_ns > timeout_ns:
            self._pulses.clear()
            self._next_barcode_us = None
            self.stopped = True
            self.host_timeout_seen = True

    def _maybe_barcode(self, host_ns: int) -> None:
        """Barcode (PROTOCOL.md section 5): start bit, gap, 32 bits of the pulse count, LSB first."""
        if self._next_barcode_us is None or self.stopped:
            return
        now_us = self.device_us(host_ns)
        if now_us < self._next_barcode_us or (self._pulses and self._pulses[-1].end_us > now_us):
            return
        bit_us = self.config.barcode_bit_ms * 1000
        t = now_us + EDGE_LEAD_US
        self.pin_log.append(PinPulse(-1, t, t + 2 * bit_us))
        t += 3 * bit_us
        for i in range(32):
            if (self.pulses_emitted >> i) & 1:
                self.pin_log.append(PinPulse(-1, t, t + bit_us))
            t += bit_us
        self._pulses.append(PinPulse(-1, now_us, t))  # pulses arriving meanwhile queue behind it
        self._next_barcode_us = now_us + self.config.barcode_interval_s * 1_000_000
