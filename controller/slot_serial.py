"""The serial slot stepper (``loop.render_ahead = 0``): everything for slot k inside slot k.

The first-wave loop, kept as the benchmark's baseline. One display slot ``k``:

0. if slot k is already missed (``schedule.is_missed``), it and every later
   slot missed at that same instant are dropped as one batch (one decision
   from one timestamp, logged as their ``started_ns``): their content is
   computed and logged with ``dropped = 1``, nothing is drawn, presented or
   pulsed (skip policy, :mod:`controller.schedule`). The slot right after a
   batch is always shown, late if computing the batch took long, so a model
   that cannot catch up cannot freeze the display in a spiral of drops;
1. wait for the deadline ``t0 + k T``; then the model step(s) for the current
   mode and the world pose (:class:`controller.modes.ContentEngine`);
2. draw and present (the target waits for the frame); the photodiode patch
   alternates every presented frame;
3. ``device.send_pulse(k)`` (and the sim device's ``on_present`` hook); when
   the target counts vblanks and the frame flipped ``m`` vblanks late, the
   next ``m`` slots are dropped (``MISSED_VBLANK``: their vblanks were taken);
4. the record goes into the preallocated :class:`controller.records.FrameRing`;
5. the next slot's model step is computed ahead (``prepare_generate``) while
   the loop waits for the next deadline; then the watchdog heartbeat.
"""

from __future__ import annotations

from controller.records import (COL_DROP_REASON, COL_DROPPED, COL_FRAME, COL_MODE, COL_MODEL_FRAME,
                                COL_PATCH, COL_POSE_READY, COL_PRESENT_SOURCE, COL_PRESENTED,
                                COL_PULSE, COL_PULSE_STATUS, COL_RENDER_DONE, COL_RENDER_START,
                                COL_SCHEDULED, COL_STARTED, NO_TIME, PULSE_NOT_ASKED, DropReason,
                                FrameRing, Mode, PresentSource)
from controller.render.flip import FlipCounter


def missed_slots(run, k: int, now: int) -> range:
    """The drop batch at slot ``k``: every slot from k on missed at ``now`` (one decision); empty if none.

    The slot right after a batch is never in one (``run.after_drop``): it is shown even
    if late, so drops cannot cascade into a frozen display. A non-empty batch sets it.
    """
    if run.after_drop:
        run.after_drop = False
        return range(k, k)
    if not run.schedule.is_missed(k, now):
        return range(k, k)
    end = run.schedule.first_playable(k, now)
    run.after_drop = True
    return range(k, end if run.stop_at is None else min(end, run.stop_at))


def pulse_status_code(status) -> int:
    """A device's ``send_pulse`` return value as the uint8 ``pulse_status`` column."""
    return PULSE_NOT_ASKED if status is None else int(status)


class SerialStepper:
    """Steps one session's slots on ``loop``'s clock, target and device, one after another."""

    def __init__(self, loop, run):
        self.loop, self.run = loop, run
        self.engine = run.engine
        self.on_present = getattr(loop.device, "on_present", None)
        self.flips = FlipCounter(loop.target)

    def prime(self) -> None:
        """Nothing to compute ahead."""

    def finish(self) -> None:
        """Nothing to release."""

    def set_mode(self, mode: str, seed: int, trial, args: dict) -> dict:
        """Switch at the next slot to run; logged at that slot."""
        run = self.run
        behaviour = args.get("behaviour")
        self.engine.set_mode(mode, seed, trial, behaviour)
        run.event("mode", {"mode": mode, "seed": seed, "trial": args.get("trial"),
                           "model_step": self.engine.steps, "behaviour": behaviour})
        run.mode, run.mode_from = mode, run.k
        return {"mode": mode, "frame": run.k}

    def step(self) -> None:
        run, loop = self.run, self.loop
        k, clock = run.k, loop.clock
        scheduled = run.schedule.deadline_ns(k)
        if self._dropped_batch(k, clock.now_ns()):
            return
        clock.sleep_until_ns(scheduled)
        started = clock.now_ns()
        if 0 <= run.stall_at <= k:  # injected stall: the first slot shown from stall_at on
            loop.stall(run, started)
        engine = self.engine
        model_frame = engine.advance_to_slot(k)
        pose_ready = clock.now_ns()
        patch = run.patch_on
        if engine.camera is not None:  # head-tracked perspective: this slot's own camera
            loop.target.set_camera(engine.camera.view, engine.camera.proj)
        if engine.mode == Mode.BLANK:
            loop.target.draw_blank(patch)
        else:
            loop.target.draw(engine.out_pos_mm, engine.out_rot, patch)
        render_done = clock.now_ns()
        presented = loop.target.present()
        missed = self.flips.missed(k)
        if self.on_present is not None:
            self.on_present(patch, presented)
        status = loop.device.send_pulse(k, presented)
        pulse = clock.now_ns()
        if run.pulse_yield_ns:  # give this CPU to the kernel's work that carries the pulse (pty/USB flush)
            loop.clock.sleep_until_ns(pulse + run.pulse_yield_ns)
        i = run.ring.slot()
        fill_times(run.ring, i, k, model_frame, scheduled, started, pose_ready, pose_ready,
                   render_done, presented, pulse)
        fill_content(run.ring, i, engine, DropReason.NONE, patch, pulse_status_code(status),
                     self.flips.source())
        run.ring.commit()
        run.patch_on = not patch
        run.presented += 1
        run.k = k + 1
        end = k + 1 + missed  # slots whose vblanks this late frame took
        for j in range(k + 1, end if run.stop_at is None else min(end, run.stop_at)):
            self._drop_slot(j, pulse, DropReason.MISSED_VBLANK)
        engine.prepare(run.k)  # the next frame's model step, while waiting for its deadline
        if loop.notifier is not None:
            loop.notifier.watchdog(pulse)

    def _dropped_batch(self, k: int, now: int) -> bool:
        """Drop every slot from k on that is missed at ``now`` (one decision); True if any."""
        batch = missed_slots(self.run, k, now)
        for j in batch:
            self._drop_slot(j, now)
        return len(batch) > 0

    def _drop_slot(self, k: int, detected: int, reason: int = DropReason.MISSED) -> None:
        """Skip slot k: content computed and logged (``started`` = when the miss was seen)."""
        run, engine = self.run, self.engine
        scheduled = run.schedule.deadline_ns(k)
        model_frame = engine.advance_to_slot(k)
        i = run.ring.slot()
        fill_times(run.ring, i, k, model_frame, scheduled, detected, self.loop.clock.now_ns(),
                   NO_TIME, NO_TIME, NO_TIME, NO_TIME)
        fill_content(run.ring, i, engine, reason, False, PULSE_NOT_ASKED, PresentSource.NONE)
        run.ring.commit()
        run.dropped += 1
        run.k = k + 1


def fill_times(ring: FrameRing, i: int, k: int, model_frame: int, scheduled: int, started: int,
               pose_ready: int, render_start: int, render_done: int, presented: int,
               pulse: int) -> None:
    """Write the time columns of record ``i`` (host monotonic ns; NO_TIME where none)."""
    t = ring.times
    t[i, COL_FRAME] = k
    t[i, COL_MODEL_FRAME] = model_frame
    t[i, COL_SCHEDULED] = scheduled
    t[i, COL_STARTED] = started
    t[i, COL_POSE_READY] = pose_ready
    t[i, COL_RENDER_START] = render_start
    t[i, COL_RENDER_DONE] = render_done
    t[i, COL_PRESENTED] = presented
    t[i, COL_PULSE] = pulse


def fill_content(ring: FrameRing, i: int, engine, reason: int, patch: bool, pulse_status: int,
                 source: int) -> None:
    """Write the flags and poses of record ``i`` from the content engine's current slot.

    ``source``: the :class:`controller.records.PresentSource` of its ``presented_ns``.
    """
    f = ring.flags
    f[i, COL_DROPPED] = reason != DropReason.NONE
    f[i, COL_MODE] = engine.mode
    f[i, COL_PATCH] = patch
    f[i, COL_DROP_REASON] = reason
    f[i, COL_PULSE_STATUS] = pulse_status
    f[i, COL_PRESENT_SOURCE] = source
    ring.pose[i] = engine.frame
    ring.world_pos_mm[i] = engine.out_pos_mm
    ring.world_rot[i] = engine.out_rot
    ring.track_int[i] = engine.track_int
    ring.track_float[i] = engine.track_float
