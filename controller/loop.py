"""The deterministic rig loop: an explicit state machine over display slots.

States are :class:`LoopState`; commands move between them by
:data:`TRANSITIONS`, which names the transient state a command passes
through (``starting`` while a session opens, ``stopping`` while its log is
flushed and closed) and the state it ends in. Each command has a handler
``_cmd_<name>``; a handler that fails leaves the loop in the state it was
in (a failed ``start`` is back in ``idle``, a failed ``mode`` keeps the
session running in its previous mode) and replies ``ok: false`` with the
error and a hint -- no command can end the loop except ``shutdown``.

A running session advances one display slot per :meth:`RigLoop.step`
through its stepper, chosen by ``loop.render_ahead`` (K):

- K = 0, :class:`controller.slot_serial.SerialStepper`: the first-wave serial
  loop (wake, model step, draw, wait for the frame, present, pulse, log),
  kept as the benchmark's baseline;
- K >= 1, :class:`controller.slot_pipelined.PipelinedStepper`: the content
  process computes poses ahead into a shared ring, frames are rendered up to K
  slots ahead into a ring of framebuffers, and at each deadline the loop only
  presents a finished frame, draws the photodiode patch and pulses.

Mode changes and stalls are applied at a slot the loop logs, so
:mod:`controller.replay` regenerates every frame bit for bit. Steady state
allocates nothing that outlives a slot (tests/test_loop_alloc.py).
"""

from __future__ import annotations

import dataclasses
import enum
import gc
import logging
import queue
from typing import Any, Callable

from controller.interfaces import ContentSource
from controller.modes import ContentEngine
from controller.realtime import controlled_collect
from controller.records import FrameRing
from controller.schedule import FrameSchedule, anchor_schedule
from vpigeon.errors import VPigeonError

logger = logging.getLogger(__name__)


class LoopState(str, enum.Enum):
    """The loop's states (a ``str`` enum: ``LoopState.IDLE == "idle"``)."""

    IDLE = "idle"
    STARTING = "starting"  # transient: a session is being opened
    RUNNING = "running"
    STOPPING = "stopping"  # transient: the session log is flushed and closed
    SHUTDOWN = "shutdown"


S = LoopState
#: (state, command) -> (transient state or None, final state)
TRANSITIONS: dict[tuple[LoopState, str], tuple[LoopState | None, LoopState]] = {
    (S.IDLE, "start"): (S.STARTING, S.RUNNING),
    (S.IDLE, "shutdown"): (None, S.SHUTDOWN),
    (S.RUNNING, "mode"): (None, S.RUNNING),
    (S.RUNNING, "stall"): (None, S.RUNNING),
    (S.RUNNING, "stop"): (S.STOPPING, S.IDLE),
    (S.RUNNING, "shutdown"): (S.STOPPING, S.SHUTDOWN),
}
_IDLE_POLL_NS = 5_000_000
_COLLECT_EVERY_POLLS = 200  # ~1 s of idle


@dataclasses.dataclass
class Command:
    """A request to the loop; ``reply`` is called with a JSON-ready dict once applied."""

    name: str
    args: dict = dataclasses.field(default_factory=dict)
    reply: Callable[[dict], None] | None = None


class Pending:
    """Returned by a handler whose result arrives later (a mode change in the content process)."""

    def __init__(self, request_id: int):
        self.request_id = request_id


@dataclasses.dataclass
class SessionRun:
    """State of one running session (built by the daemon's session factory).

    Exactly one of ``engine`` (serial loop, K = 0) and ``content`` (render-ahead
    pipeline: :class:`controller.content_ring.InlineContent` or
    :class:`controller.content_proc.ContentProcess`) is set.
    """

    ring: FrameRing
    schedule: FrameSchedule
    engine: ContentEngine | None = None  # the serial loop's engine
    content: ContentSource | None = None  # the pipeline's content source
    render_ahead: int = 0
    pulse_yield_ns: int = 0  # the loop sleeps this long after each pulse (loop.pulse_yield_us)
    closedloop_render_ahead: int = 1  # frames rendered ahead of closed-loop slots (tracking.render_ahead)
    log: Any = None  # SessionLog or None
    stop_at: int | None = None  # first slot not to run (--seconds)
    k: int = 0
    patch_on: bool = True
    presented: int = 0
    dropped: int = 0
    stall_at: int = -1
    stall_ns: int = 0
    info: dict = dataclasses.field(default_factory=dict)
    lead_slots: int = 3  # slot 0 is due this many periods after the session is ready
    after_drop: bool = False  # the next slot follows a drop batch: show it even if late
    mode: str = "blank"  # the mode the session is in (the latest change accepted) ...
    mode_from: int = 0  # ... from this slot on (a change applies at a slot the content reaches)
    start_args: dict = dataclasses.field(default_factory=dict)
    end_meta: dict = dataclasses.field(default_factory=dict)  # meta key -> callable, logged at the end

    def begin(self, now_ns: int, timing=None) -> None:
        """Anchor the schedule: slot 0 at ``now_ns`` + ``lead_slots`` periods (once, never again).

        ``timing``: the display's measured refresh (a vsync target's ``session_timing()``):
        then the schedule runs on the measured rate and slot 0 is on a vblank.
        """
        self.schedule = anchor_schedule(self.schedule, now_ns, self.lead_slots, timing)
        if self.log is not None:
            self.log.set_meta("t0_ns", self.schedule.t0_ns)
            if timing is not None:
                self.log.set_meta("period_ns", self.schedule.period_ns)
                self.log.set_meta("display_timing", timing.as_dict())

    def event(self, kind: str, detail: dict, frame_id: int | None = None) -> None:
        if self.log is not None:
            self.log.event(kind, self.k if frame_id is None else frame_id, detail)


class RigLoop:
    """Runs sessions on a clock, a render target and a sync device.

    Parameters
    ----------
    clock : Clock
    target : RenderTarget
        With ``start_ring``/``render_slot``/``slot_ready``/``present_slot`` for K >= 1.
    device : SyncDevice
    open_session : callable
        ``open_session(args: dict, now_ns: int) -> SessionRun`` (the daemon's factory;
        it sets the first mode; the loop anchors the schedule once it returns).
    resolve_mode : callable
        ``resolve_mode(args: dict) -> (mode, seed, trial)`` validates a mode request.
    notifier : SdNotifier, optional
        Gets ``watchdog(now_ns)`` once per slot (and per idle poll).
    """

    def __init__(self, clock, target, device, open_session, resolve_mode, notifier=None):
        self.clock, self.target, self.device = clock, target, device
        self.open_session, self.resolve_mode = open_session, resolve_mode
        self.notifier = notifier
        self.commands: queue.SimpleQueue = queue.SimpleQueue()
        self.state = LoopState.IDLE
        self.run_: SessionRun | None = None
        self.stepper = None
        self.sessions_done = 0
        self.last_session: dict = {}
        self.ended_sessions: list[str] = []  # session file of every session that ended (in order)
        self._idle_polls = 0
        self._pending: dict[int, Command] = {}
        self.shutdown_requested = False
        # a vsync window: measured refresh at session start, events polled while idle
        self._session_timing = getattr(target, "session_timing", None)
        self._idle_hook = getattr(target, "idle", None)

    # -- commands ----------------------------------------------------------
    def submit(self, name: str, args: dict | None = None, reply=None) -> None:
        """Queue a command (thread-safe); it is applied between slots."""
        if name == "shutdown":
            self.shutdown_requested = True  # also ends an injected stall early
        self.commands.put(Command(name, args or {}, reply))

    def apply_commands(self) -> None:
        """Apply every queued command now (between slots)."""
        while not self.commands.empty():
            cmd = self.commands.get()
            result = self._apply(cmd)
            if isinstance(result, Pending):
                self._pending[result.request_id] = cmd
            elif cmd.reply is not None:
                cmd.reply(result)

    def _apply(self, cmd: Command):
        step = TRANSITIONS.get((self.state, cmd.name))
        if step is None:
            allowed = sorted(c for s, c in TRANSITIONS if s == self.state)
            return {"ok": False, "error": f"command {cmd.name!r} not allowed in state "
                    f"{self.state.value!r} (allowed: {', '.join(allowed)})",
                    "hint": "see `vpigeon ctl status`"}
        transient, final = step
        before = self.state
        if transient is not None:
            self.state = transient
        try:
            result = getattr(self, f"_cmd_{cmd.name}")(cmd.args) or {}
        except VPigeonError as exc:
            self.state = before
            return {"ok": False, "error": str(exc), "hint": exc.hint}
        except Exception as exc:  # an unforeseen bug in a command must not end the loop
            self.state = before
            logger.exception("command %s failed", cmd.name)
            return {"ok": False, "error": f"{cmd.name}: {type(exc).__name__}: {exc}",
                    "hint": "the loop kept its previous state; report this with the daemon's log"}
        self.state = final
        if isinstance(result, Pending):
            return result
        return {"ok": True, "state": final.value, **result}

    def _cmd_start(self, args: dict) -> dict:
        self.resolve_mode(args)  # validate before opening anything
        run = self.open_session(args, self.clock.now_ns())
        try:
            timing = self._session_timing() if self._session_timing is not None else None
            self.stepper = self._make_stepper(run)
            self.stepper.prime()
        except BaseException:
            self.stepper = None
            self._end_log(run, "start_failed")
            raise
        run.begin(self.clock.now_ns(), timing)  # anchored after the (slow) session open
        if run.content is not None:
            run.content.anchor(run.schedule.t0_ns, run.schedule.rate_hz)
        self.run_ = run
        return {"session": run.info.get("path", "")}

    def _make_stepper(self, run: SessionRun):
        if run.content is None:
            from controller.slot_serial import SerialStepper
            return SerialStepper(self, run)
        from controller.slot_pipelined import PipelinedStepper
        return PipelinedStepper(self, run)

    def _cmd_mode(self, args: dict):
        mode, seed, trial = self.resolve_mode(args)  # closedloop: its behaviour is checked too
        return self.stepper.set_mode(mode, seed, trial, args)

    def mode_applied(self, request_id: int, slot: int, model_step: int, mode: str, seed: int,
                     trial_arg, behaviour: str | None = None) -> None:
        """Log a mode change at the slot it took effect and answer its command (stepper calls it)."""
        run = self.run_
        run.event("mode", {"mode": mode, "seed": seed, "trial": trial_arg, "model_step": model_step,
                           "behaviour": behaviour}, frame_id=slot)
        run.mode, run.mode_from = mode, slot
        cmd = self._pending.pop(request_id, None)
        if cmd is not None and cmd.reply is not None:
            reply = {"ok": True, "state": self.state.value, "mode": mode, "frame": slot}
            cmd.reply(reply if behaviour is None else {**reply, "behaviour": behaviour})

    def mode_refused(self, request_id: int, error: str, hint: str | None) -> None:
        """A mode change the content source could not make: answer its command; the mode goes on."""
        cmd = self._pending.pop(request_id, None)
        if cmd is not None and cmd.reply is not None:
            cmd.reply({"ok": False, "error": error, "hint": hint or "the previous mode goes on"})

    def _cmd_stall(self, args: dict) -> dict:
        """Stall the first presented slot >= ``frame`` (default: the next) for ``ms``."""
        run = self.run_
        run.stall_at = max(run.k, int(args.get("frame", run.k)))
        run.stall_ns = int(float(args.get("ms", 100)) * 1e6)
        return {"stall_at": run.stall_at, "stall_ms": run.stall_ns / 1e6}

    def _cmd_stop(self, args: dict) -> dict:
        return self._close_session("stop")

    def _cmd_shutdown(self, args: dict) -> dict:
        why = str(args.get("reason", "shutdown"))  # e.g. "window closed (Esc)"
        return self._close_session(why) if self.run_ is not None else {}

    def close_after_fault(self) -> None:
        """End a running session after a fault (the daemon closes the parts)."""
        if self.run_ is not None:
            self._close_session("fault")

    def _close_session(self, why: str) -> dict:
        run = self.run_
        if self.stepper is not None:
            self.stepper.finish()
        self._end_log(run, why)
        self.last_session = {"session": run.info.get("path", ""), "frames": run.k,
                             "presented": run.presented, "dropped": run.dropped}
        for cmd in self._pending.values():  # mode changes the session ended before
            if cmd.reply is not None:
                cmd.reply({"ok": False, "error": "the session ended before the mode change applied"})
        self._pending.clear()
        self.run_, self.stepper = None, None
        self.ended_sessions.append(run.info.get("path", ""))
        self.sessions_done += 1
        gc.collect()  # between sessions: the one full collection (the GC is off while running)
        if why != "fault":  # after a fault the target may be unusable; the daemon closes it
            self.target.draw_blank(False)
            self.target.present()
        return self.last_session

    def _end_log(self, run: SessionRun, why: str) -> None:
        run.event("session_end", {"reason": why, "frames": run.k, "dropped": run.dropped})
        if run.log is not None:
            self._settle_pulses()
            counters = getattr(self.device, "counters", None)
            if counters is not None:
                run.log.set_meta("device_counters", counters())
            for key, value in run.end_meta.items():
                run.log.set_meta(key, value())
            run.log.close()

    def _settle_pulses(self, timeout_ns: int = 1_000_000_000) -> None:
        """Before the log closes: let the last pulses' ACKs (or their timeouts) arrive, <= 1 s.

        Longer than the sync client's ACK timeout (0.5 s), so that a last pulse
        whose ACK was lost ends ``no_ack`` in its row rather than ``sent``.
        """
        counters = getattr(self.device, "counters", None)
        if counters is None:
            return
        deadline = self.clock.now_ns() + timeout_ns
        while counters().get("pending_acks", 0) and self.clock.now_ns() < deadline:
            self.clock.sleep_until_ns(self.clock.now_ns() + 2_000_000)

    # -- running -------------------------------------------------------------
    def run(self) -> None:
        """Run until ``shutdown`` (from a command, or when a ``stop_at`` session ends)."""
        while self.state is not LoopState.SHUTDOWN:
            self.step()

    def step(self) -> None:
        """Apply queued commands, then run one display slot (or one idle poll)."""
        self.apply_commands()
        run = self.run_
        if self.state is LoopState.RUNNING and run is not None:
            if run.stop_at is not None and run.k >= run.stop_at:
                self._apply(Command("shutdown"))
                return
            self.stepper.step()
        elif self.state is not LoopState.SHUTDOWN:
            self._idle_wait()

    def _idle_wait(self) -> None:
        now = self.clock.now_ns()
        if self.notifier is not None:
            self.notifier.watchdog(now)
        self._idle_polls += 1
        if self._idle_polls % _COLLECT_EVERY_POLLS == 0:
            controlled_collect()  # the GC is disabled while the daemon runs; collect when idle
        if self._idle_hook is not None:
            self._idle_hook()  # a window's events (Esc, close) are seen while idle too
        self.clock.sleep_until_ns(now + _IDLE_POLL_NS)

    def stall(self, run: SessionRun, started_ns: int) -> None:
        """The injected stall, if due; interruptible by ``shutdown`` (sleeps in 10 ms pieces)."""
        run.stall_at = -1
        run.event("stall", {"ms": run.stall_ns / 1e6})
        end = started_ns + run.stall_ns
        clock = self.clock
        while not self.shutdown_requested:
            now = clock.now_ns()
            if now >= end:
                return
            clock.sleep_until_ns(min(end, now + 10_000_000))

    def status(self) -> dict:
        """A JSON-ready snapshot (read from another thread; values may be one slot old)."""
        run = self.run_
        out = {"state": self.state.value, "sessions_done": self.sessions_done}
        if run is not None:
            out.update(frame=run.k, presented=run.presented, dropped=run.dropped,
                       mode=run.mode, mode_from_frame=run.mode_from, session=run.info.get("path", ""),
                       render_ahead=run.render_ahead)
        elif self.last_session:
            out["last_session"] = self.last_session
        return out
