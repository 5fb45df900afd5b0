"""The device's replies other than acknowledgements, and what they say about the device.

:class:`ReplyHandler` is the link's one place for INFO, CONFIG_ACK, PONG,
PHOTODIODE, HEARTBEAT, STOPPED and ERROR: it keeps what the handshake waits
for (``info``, ``config_ack``), feeds the clock sync from PONGs, counts lost
photodiode edges, refuses pulses named by ERRORs, settles pulses from the
HEARTBEAT count of edges, and notices a device that rebooted with the port
open (:attr:`reboot`: a HEARTBEAT without the configured bit, its clock going
back or jumping ahead, an INFO nobody asked for, a pulse refused
NOT_CONFIGURED). It runs on the link's reader thread (like
:class:`~firmware_bridge.acks.AckHandler`) and reports through the
:class:`~firmware_bridge.linkevents.LinkListener`.
"""

from __future__ import annotations

import threading
from collections import deque

from firmware_bridge import messages as m
from firmware_bridge.clocksync import ClockSync, PingSample, Unwrapper32
from firmware_bridge.linkevents import LinkCounters, LinkEvent, LinkEventKind, LinkListener
from firmware_bridge.portwriter import PortWriter
from firmware_bridge.pulses import PulseLedger, PulseStatus

#: between two HEARTBEATs the device clock may not run ahead of host time by more than this (else: rebooted)
CLOCK_JUMP_NS = 1_000_000_000
_PULSE_TYPES = (m.Pulse.TYPE, m.PulseBy.TYPE)
#: ERROR codes that refuse a pulse -> the frame's later status
_REFUSED = {m.ErrorCode.BUSY: PulseStatus.BUSY, m.ErrorCode.BAD_ARG: PulseStatus.REJECTED,
            m.ErrorCode.LATE: PulseStatus.LATE, m.ErrorCode.NOT_CONFIGURED: PulseStatus.REBOOTED}


class ReplyHandler:
    """Handles every reply but ACK / ACK_MASK (reader thread only); see the module docstring."""

    def __init__(self, config: m.Config, ledger: PulseLedger, writer: PortWriter, unwrapper: Unwrapper32,
                 clock_sync: ClockSync, counters: LinkCounters, listener: LinkListener, clock):
        self.config = config  # what the link sends: the CONFIG_ACK must echo it
        self.ledger, self.writer, self.unwrapper, self.clock_sync = ledger, writer, unwrapper, clock_sync
        self.counters, self.listener, self.clock = counters, listener, clock
        self.stopped = threading.Event()
        self.info: m.Info | None = None
        self.config_ack: m.ConfigAck | None = None
        self.last_heartbeat: m.Heartbeat | None = None
        #: the latest PING/PONG exchanges (newest last)
        self.ping_samples: deque[PingSample] = deque(maxlen=64)
        #: why a reply says the device rebooted (None: nothing says so)
        self.reboot: str | None = None
        self._last_hb: tuple[int, int] | None = None  # (device µs unwrapped, host rx ns) of the last HEARTBEAT
        self._pd_last_count = -1
        self._handlers = {m.Info: self._on_info, m.ConfigAck: self._on_config_ack, m.Pong: self._on_pong,
                          m.Photodiode: self._on_photodiode, m.Heartbeat: self._on_heartbeat,
                          m.Stopped: self._on_stopped, m.Error: self._on_error}

    def new_conversation(self) -> m.Info | None:
        """A handshake starts: forget what the last one learnt; returns its INFO (None: none yet)."""
        previous, self.info, self.config_ack = self.info, None, None
        self._last_hb, self.reboot = None, None
        self._pd_last_count = -1
        self.stopped.clear()
        return previous

    def dispatch(self, msg: m.Message, rx_ns: int) -> None:
        """Handle one reply (not an ACK / ACK_MASK) that arrived at host ``rx_ns``."""
        self._handlers[type(msg)](msg, rx_ns)

    def _on_info(self, msg: m.Info, rx_ns: int) -> None:
        if self.writer.up:
            self.reboot = "INFO not asked for"
        self.info = msg
        self.listener.on_message(msg)

    def _on_config_ack(self, msg: m.ConfigAck, rx_ns: int) -> None:
        if tuple(getattr(msg, f) for f in m.field_names(m.ConfigAck)) != tuple(
                getattr(self.config, f) for f in m.field_names(m.Config)):
            self.counters.config_mismatch += 1
        self.config_ack = msg
        self.listener.on_message(msg)

    def _on_pong(self, msg: m.Pong, rx_ns: int) -> None:
        h0 = self.writer.ping_h0.pop(msg.token, None)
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
        self.listener.on_photodiode(msg.edge, self.unwrapper.unwrap(msg.t_us), msg.count, self.clock_sync.epoch)

    def _on_heartbeat(self, msg: m.Heartbeat, rx_ns: int) -> None:
        device_us = self.unwrapper.unwrap(msg.t_us)
        self.counters.heartbeats += 1
        if msg.status & m.STATUS_HOST_TIMEOUT and not (
                self.last_heartbeat and self.last_heartbeat.status & m.STATUS_HOST_TIMEOUT):
            self.counters.device_host_timeouts += 1
        if self.writer.up:
            self._check_reboot(msg, device_us, rx_ns)
            if self.reboot is None and self.writer.deadlines:
                self._count_edges(msg, rx_ns)
        self._last_hb = (device_us, rx_ns)
        self.last_heartbeat = msg
        self.listener.on_message(msg)

    def _check_reboot(self, msg: m.Heartbeat, device_us: int, rx_ns: int) -> None:
        """A configured device reports configured, and its clock neither goes back nor outruns host time."""
        if not msg.status & m.STATUS_CONFIGURED:
            self.reboot = f"HEARTBEAT status 0x{msg.status:02x}: not configured"
        elif self._last_hb is not None:
            dev_dt_ns = (device_us - self._last_hb[0]) * 1000
            host_dt_ns = rx_ns - self._last_hb[1]  # only ever longer than the device's (a late reader)
            if dev_dt_ns <= 0 or dev_dt_ns > host_dt_ns + CLOCK_JUMP_NS:
                self.reboot = f"device clock jumped {dev_dt_ns / 1e6:+.1f} ms in {host_dt_ns / 1e6:.1f} ms"

    def _count_edges(self, msg: m.Heartbeat, rx_ns: int) -> None:
        """The device's count of edges settles NO_ACK pulses (PulseLedger.count_edges); logged as an event."""
        said = self.ledger.count_edges(msg.pulses, msg.t_us, rx_ns)
        if said is not None:
            event = LinkEvent(LinkEventKind.EDGE_COUNT, said.first_frame_id, self.clock.now_ns(), said.describe())
            self.listener.on_link_event(event)

    def _on_stopped(self, msg: m.Stopped, rx_ns: int) -> None:
        self.unwrapper.unwrap(msg.t_us)
        self.stopped.set()
        self.listener.on_message(msg)

    def _on_error(self, msg: m.Error, rx_ns: int) -> None:
        self.counters.device_errors += 1
        if msg.ref_type in _PULSE_TYPES and msg.code in _REFUSED:
            self.ledger.on_refused(msg.ref_seq, _REFUSED[msg.code])
            if msg.code == m.ErrorCode.NOT_CONFIGURED and self.writer.up:
                self.reboot = "a pulse was refused: device not configured"
        self.listener.on_message(msg)
