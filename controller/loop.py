"""The deterministic rig loop: an explicit state machine over display slots.

States and commands are data (:data:`TRANSITIONS`); each command has a handler
``_cmd_<name>``. ``idle`` -> ``start`` -> ``running``; ``running`` accepts
``mode`` and ``stall`` (an injected stall, for tests and the watchdog check);
``stop`` goes through ``stopping`` (log flushed and closed) back to ``idle``;
``shutdown`` ends :meth:`RigLoop.run` from any state.

One display slot ``k`` of a running session (:meth:`RigLoop._run_slot`):

0. if slot k is already missed (``schedule.is_missed``), it and every later
   slot missed at that same instant are dropped as one batch (one decision
   from one timestamp, logged as their ``started_ns``): their content is
   computed and logged with ``dropped = 1``, nothing is drawn, presented or
   pulsed (skip policy, :mod:`controller.schedule`). The slot right after a
   batch is always shown, late if computing the batch took long, so a model
   that cannot catch up cannot freeze the display in a spiral of drops;
1. wait for the deadline ``t0 + k T``; then the model step(s) for the current
   mode and the world pose (:class:`controller.modes.ContentEngine`);
2. render and present; the photodiode patch alternates every presented frame;
3. ``device.send_pulse(k)`` (and the sim device's ``on_present`` hook);
4. the record goes into the preallocated :class:`controller.records.FrameRing`;
5. the next slot's model step is computed ahead (``prepare_generate``) while
   the loop waits for the next deadline; then the watchdog heartbeat
   (sd_notify ``WATCHDOG=1`` when due).

Steady state allocates nothing that outlives a slot (tests/test_loop_alloc.py).
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import queue
from typing import Any, Callable

from controller.modes import ContentEngine
from controller.realtime import controlled_collect
from controller.records import (COL_DROPPED, COL_FRAME, COL_MODE, COL_MODEL_FRAME, COL_PATCH,
                                COL_POSE_READY, COL_PRESENTED, COL_PULSE, COL_RENDER_DONE,
                                COL_SCHEDULED, COL_STARTED, MODE_CODES, NO_TIME, FrameRing)
from controller.schedule import FrameSchedule
from vpigeon.errors import VPigeonError

logger = logging.getLogger(__name__)

#: (state, command) -> next state
TRANSITIONS: dict[tuple[str, str], str] = {
    ("idle", "start"): "running",
    ("idle", "shutdown"): "shutdown",
    ("running", "mode"): "running",
    ("running", "stall"): "running",
    ("running", "stop"): "idle",
    ("running", "shutdown"): "shutdown",
}
STATES = ("idle", "running", "stopping", "shutdown")
_IDLE_POLL_NS = 5_000_000
_COLLECT_EVERY_POLLS = 200  # ~1 s of idle


@dataclasses.dataclass
class Command:
    """A request to the loop; ``reply`` is called with a JSON-ready dict once applied."""

    name: str
    args: dict = dataclasses.field(default_factory=dict)
    reply: Callable[[dict], None] | None = None


@dataclasses.dataclass
class SessionRun:
    """State of one running session (built by the daemon's session factory)."""

    engine: ContentEngine
    ring: FrameRing
    schedule: FrameSchedule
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

    def begin(self, now_ns: int) -> None:
        """Anchor the schedule: slot 0 at ``now_ns`` + ``lead_slots`` periods (once, never again)."""
        s = self.schedule
        t0_ns = now_ns + self.lead_slots * s.period_ns
        self.schedule = FrameSchedule(t0_ns, s.rate_hz, s.drop_threshold)
        if self.log is not None:
            self.log.set_meta("t0_ns", t0_ns)

    def event(self, kind: str, detail: dict) -> None:
        if self.log is not None:
            self.log.event(kind, self.k, detail)


class RigLoop:
    """Runs sessions on a clock, a render target and a sync device.

    Parameters
    ----------
    clock : Clock
    target : RenderTarget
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
        self.on_present = getattr(device, "on_present", None)
        self.commands: queue.SimpleQueue = queue.SimpleQueue()
        self.state = "idle"
        self.run_: SessionRun | None = None
        self.sessions_done = 0
        self.last_session: dict = {}
        self._idle_polls = 0

    # -- commands ----------------------------------------------------------
    def submit(self, name: str, args: dict | None = None, reply=None) -> None:
        """Queue a command (thread-safe); it is applied between slots."""
        self.commands.put(Command(name, args or {}, reply))

    def _apply_commands(self) -> None:
        while not self.commands.empty():
            cmd = self.commands.get()
            result = self._apply(cmd)
            if cmd.reply is not None:
                cmd.reply(result)

    def _apply(self, cmd: Command) -> dict:
        nxt = TRANSITIONS.get((self.state, cmd.name))
        if nxt is None:
            allowed = sorted(c for s, c in TRANSITIONS if s == self.state)
            return {"ok": False, "error": f"command {cmd.name!r} not allowed in state "
                    f"{self.state!r} (allowed: {', '.join(allowed)})"}
        try:
            result = getattr(self, f"_cmd_{cmd.name}")(cmd.args) or {}
        except VPigeonError as exc:
            return {"ok": False, "error": str(exc), "hint": exc.hint}
        self.state = nxt
        return {"ok": True, "state": nxt, **result}

    def _cmd_start(self, args: dict) -> dict:
        self.resolve_mode(args)  # validate before opening anything
        run = self.open_session(args, self.clock.now_ns())
        run.begin(self.clock.now_ns())  # anchored after the (slow) session open
        self.run_ = run
        return {"session": run.info.get("path", "")}

    def _cmd_mode(self, args: dict) -> dict:
        run = self.run_
        mode, seed, trial = self.resolve_mode(args)
        run.engine.set_mode(mode, seed, trial)
        run.event("mode", {"mode": mode, "seed": seed, "trial": args.get("trial"),
                           "model_step": run.engine.steps})
        return {"mode": mode, "frame": run.k}

    def _cmd_stall(self, args: dict) -> dict:
        """Stall the first presented slot >= ``frame`` (default: the next) for ``ms``."""
        run = self.run_
        run.stall_at = max(run.k, int(args.get("frame", run.k)))
        run.stall_ns = int(float(args.get("ms", 100)) * 1e6)
        return {"stall_at": run.stall_at, "stall_ms": run.stall_ns / 1e6}

    def _cmd_stop(self, args: dict) -> dict:
        return self._close_session("stop")

    def _cmd_shutdown(self, args: dict) -> dict:
        return self._close_session("shutdown") if self.run_ is not None else {}

    def _close_session(self, why: str) -> dict:
        run = self.run_
        self.state = "stopping"
        run.event("session_end", {"reason": why, "frames": run.k, "dropped": run.dropped})
        if run.log is not None:
            counters = getattr(self.device, "counters", None)
            if counters is not None:
                run.log.set_meta("device_counters", counters())
            run.log.close()
        self.last_session = {"session": run.info.get("path", ""), "frames": run.k,
                             "presented": run.presented, "dropped": run.dropped}
        self.run_ = None
        self.sessions_done += 1
        gc.collect()  # between sessions: the one full collection (the GC is off while running)
        if why != "fault":  # after a fault the target may be unusable; the daemon closes it
            self.target.draw_blank(False)
            self.target.present()
        return self.last_session

    # -- running -------------------------------------------------------------
    def run(self) -> None:
        """Run until ``shutdown`` (from a command, or when a ``stop_at`` session ends)."""
        while self.state != "shutdown":
            self._apply_commands()
            run = self.run_
            if self.state == "running" and run is not None:
                if run.stop_at is not None and run.k >= run.stop_at:
                    self._apply(Command("shutdown"))
                    continue
                self._run_slot(run)
            else:
                self._idle_wait()

    def _idle_wait(self) -> None:
        now = self.clock.now_ns()
        if self.notifier is not None:
            self.notifier.watchdog(now)
        self._idle_polls += 1
        if self._idle_polls % _COLLECT_EVERY_POLLS == 0:
            controlled_collect()  # the GC is disabled while the daemon runs; collect when idle
        self.clock.sleep_until_ns(now + _IDLE_POLL_NS)

    def _run_slot(self, run: SessionRun) -> None:
        k, clock = run.k, self.clock
        scheduled = run.schedule.deadline_ns(k)
        if self._dropped_batch(run, k, clock.now_ns()):
            return
        clock.sleep_until_ns(scheduled)
        started = clock.now_ns()
        if 0 <= run.stall_at <= k:  # injected stall: the first slot shown from stall_at on
            run.stall_at = -1
            run.event("stall", {"ms": run.stall_ns / 1e6})
            clock.sleep_until_ns(started + run.stall_ns)
        engine = run.engine
        model_frame = engine.advance_to_slot(k)
        pose_ready = clock.now_ns()
        patch = run.patch_on
        if engine.mode == 3:
            self.target.draw_blank(patch)
        else:
            self.target.draw(engine.out_pos_mm, engine.out_rot, patch)
        render_done = clock.now_ns()
        presented = self.target.present()
        if self.on_present is not None:
            self.on_present(patch, presented)
        self.device.send_pulse(k)
        pulse = clock.now_ns()
        i = run.ring.slot()
        _fill_times(run.ring, i, k, model_frame, scheduled, started, pose_ready, render_done,
                    presented, pulse)
        _fill_content(run.ring, i, engine, False, patch)
        run.ring.commit()
        run.patch_on = not patch
        run.presented += 1
        run.k = k + 1
        engine.prepare(k + 1)  # the next frame's model step, while waiting for its deadline
        if self.notifier is not None:
            self.notifier.watchdog(pulse)

    def _dropped_batch(self, run: SessionRun, k: int, now: int) -> bool:
        """Drop every slot from k on that is missed at ``now`` (one decision); True if any."""
        if run.after_drop:
            run.after_drop = False  # the slot after a drop batch is shown even if late (no spiral)
            return False
        if not run.schedule.is_missed(k, now):
            return False
        end = run.schedule.first_playable(k, now)
        for j in range(k, end if run.stop_at is None else min(end, run.stop_at)):
            self._drop_slot(run, j, now)
        run.after_drop = True
        return True

    def _drop_slot(self, run: SessionRun, k: int, detected: int) -> None:
        """Skip slot k: content computed and logged (``started`` = when the miss was seen)."""
        engine = run.engine
        scheduled = run.schedule.deadline_ns(k)
        model_frame = engine.advance_to_slot(k)
        i = run.ring.slot()
        _fill_times(run.ring, i, k, model_frame, scheduled, detected, self.clock.now_ns(),
                    NO_TIME, NO_TIME, NO_TIME)
        _fill_content(run.ring, i, engine, True, False)
        run.ring.commit()
        run.dropped += 1
        run.k = k + 1

    def status(self) -> dict:
        """A JSON-ready snapshot (read from another thread; values may be one slot old)."""
        run = self.run_
        out = {"state": self.state, "sessions_done": self.sessions_done}
        if run is not None:
            mode = next(n for n, c in MODE_CODES.items() if c == run.engine.mode)
            out.update(frame=run.k, presented=run.presented, dropped=run.dropped, mode=mode,
                       session=run.info.get("path", ""))
        elif self.last_session:
            out["last_session"] = self.last_session
        return out


def _fill_times(ring: FrameRing, i: int, k: int, model_frame: int, scheduled: int, started: int,
                pose_ready: int, render_done: int, presented: int, pulse: int) -> None:
    t = ring.times
    t[i, COL_FRAME] = k
    t[i, COL_MODEL_FRAME] = model_frame
    t[i, COL_SCHEDULED] = scheduled
    t[i, COL_STARTED] = started
    t[i, COL_POSE_READY] = pose_ready
    t[i, COL_RENDER_DONE] = render_done
    t[i, COL_PRESENTED] = presented
    t[i, COL_PULSE] = pulse


def _fill_content(ring: FrameRing, i: int, engine: ContentEngine, dropped: bool, patch: bool) -> None:
    f = ring.flags
    f[i, COL_DROPPED] = dropped
    f[i, COL_MODE] = engine.mode
    f[i, COL_PATCH] = patch
    ring.pose[i] = engine.frame
    ring.world_pos_mm[i] = engine.out_pos_mm
    ring.world_rot[i] = engine.out_rot
