"""Acknowledgements: ACK (firmware < 0.3) and ACK_MASK (0.3) into resolved pulses and ACK records.

:class:`AckHandler` is the link's one place for what an acknowledgement
means (PROTOCOL.md section 4): the named pulse is ACKED with its edge time;
with ACK_MASK the open pulses of the 32 frame ids before it are settled --
``fired`` (the edge happened, its own ACK was lost; the latest of them gets
its edge time from ``prev_t_us`` and is ACKED), ``no_edge`` (the device
never produced it) --; a repeat of the device's latest ACK_MASK (sent after
a HEARTBEAT while pulses arrive) is not unexpected; and an acknowledgement of
a pulse that a link loss left ``link_timeout`` / ``disconnected`` revises it
(a device that came back without a reboot). It runs on the link's reader
thread and reports through :meth:`LinkListener.on_ack`.
"""

from __future__ import annotations

from firmware_bridge import messages as m
from firmware_bridge.clocksync import ClockSync, Unwrapper32
from firmware_bridge.linkevents import LinkCounters, LinkListener
from firmware_bridge.pulses import PulseLedger, PulseStatus


class AckHandler:
    """Resolves the :class:`PulseLedger` from acknowledgements (reader thread only)."""

    def __init__(self, ledger: PulseLedger, unwrapper: Unwrapper32, clock_sync: ClockSync,
                 counters: LinkCounters, listener: LinkListener):
        self.ledger, self.unwrapper, self.clock_sync = ledger, unwrapper, clock_sync
        self.counters, self.listener = counters, listener
        self._last_ack_mask: tuple[int, int] | None = None  # (frame_id, t_us) of the latest ACK_MASK

    def on_ack(self, msg: m.Ack, rx_ns: int) -> None:
        """ACK of firmware < 0.3: the named open pulse is ACKED (open ones before it become NO_ACK)."""
        pos = self.ledger.find_open(msg.frame_id)
        if pos < 0 and self._revise(msg.frame_id, msg.t_us, rx_ns):
            return
        if pos < 0:
            self.ledger.unexpected_acks += 1
        self._acked(pos, msg.t_us, rx_ns)

    def on_ack_mask(self, msg: m.AckMask, rx_ns: int) -> None:
        """ACK_MASK: the named pulse, the 32 before it, a repeat or a revision (module docstring)."""
        led, key = self.ledger, (msg.frame_id, msg.t_us)
        repeat, self._last_ack_mask = key == self._last_ack_mask, key
        pos = led.find_open(msg.frame_id)
        timed = led.settle_before(pos if pos >= 0 else led.published, msg.frame_id, msg.fired_before,
                                  m.ACK_MASK_BITS)
        if timed >= 0:  # its own ACK was lost; this one carries its edge time
            self.counters.acks_recovered += 1
            self._acked(timed, msg.prev_t_us, rx_ns)
        led.revise_fired(msg.frame_id, msg.fired_before, m.ACK_MASK_BITS)
        if pos >= 0 or not self._revise(msg.frame_id, msg.t_us, rx_ns):
            self._acked(pos, msg.t_us, rx_ns)
            if pos < 0 and repeat:
                self.counters.ack_mask_repeats += 1
            elif pos < 0:
                led.unexpected_acks += 1

    def _acked(self, pos: int, t_us: int, rx_ns: int) -> None:
        """The pulse at ledger ``pos`` (-1: none open) had its leading edge at device ``t_us`` (u32)."""
        device_us = self.unwrapper.unwrap(t_us)
        if pos >= 0:  # the record first, then the count: whoever sees the count can drain the record
            self.listener.on_ack(self.ledger.frame_at(pos), device_us, rx_ns, self.clock_sync.epoch)
            self.ledger.resolve_ack(pos)

    def _revise(self, frame_id: int, t_us: int, rx_ns: int) -> bool:
        """A late ACK for a pulse the link loss left ``link_timeout``/``disconnected``: it fired after all."""
        frame = self.ledger.revise(frame_id, PulseStatus.ACKED)
        if frame < 0:
            return False
        self.listener.on_ack(frame, self.unwrapper.unwrap(t_us), rx_ns, self.clock_sync.epoch)
        return True
