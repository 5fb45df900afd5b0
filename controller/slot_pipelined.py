"""The pipelined slot stepper (``loop.render_ahead = K >= 1``): present finished frames on time.

Content is computed ahead by the content source (the content process, or
:class:`controller.content_ring.InlineContent` in tests) into a
:class:`controller.content_ring.ContentRing`; frames are rendered up to K
slots ahead into the target's ring of K + 1 framebuffers
(:mod:`controller.render.render_ring`). One display slot ``k``:

1. drop batch: if slot k is already missed when the loop reaches it, it and
   every slot missed at that instant are dropped (``DropReason.MISSED``), as
   in the serial loop; the slot after a batch is shown even if late;
2. render ahead: submit the frames of slots ``next .. k + K`` whose content is
   ready, while there is time before the deadline (the vertex work runs in
   this thread; the rasteriser finishes the frame in its own threads);
3. wait for the deadline ``t0 + k T`` (sleep, then spin);
4. present: if slot k's frame is finished (its fence has signalled; the loop
   waits for it up to the drop threshold, ``loop.drop_threshold`` of a period
   after the deadline, as the serial loop may start a slot that late), show it
   with the photodiode patch (which alternates per presented frame), then send
   its sync pulse at once, from this thread; otherwise the slot is a logged
   drop (``NO_CONTENT`` or ``NOT_RENDERED``) and nothing is pulsed.
   When the target counts vblanks (driver flip times) and slot k flipped
   ``m`` vblanks late, the next ``m`` slots lost their vblanks to it and are
   dropped (``MISSED_VBLANK``, :class:`controller.render.flip.FlipCounter`);
5. commit the records of the decided slots whose content is in the ring
   (in slot order; a dropped slot's content is logged too, so replay stays
   exact), release those ring rows, wake the content producer, pet the watchdog.

Mode changes are sent to the content source, which applies them at the next
slot it computes and reports that slot; the loop logs the change there.

Closed loop (docs/rig.md, "Closed loop"): a closed-loop slot's content is
computed just before its deadline (``tracking.content_lead_us``) and only
``tracking.render_ahead`` frames ahead, so in step 2 the loop waits (without
spinning) for slot k's content when it is not there yet and renders it as
soon as it comes; it gives up 1 ms before the deadline's spin (the slot is
then a logged drop).
"""

from __future__ import annotations

import numpy as np

from controller.records import (COL_DROP_REASON, COL_DROPPED, COL_FRAME, COL_MODE, COL_MODEL_FRAME,
                                COL_PATCH, COL_POSE_READY, COL_PRESENT_SOURCE, COL_PRESENTED,
                                COL_PULSE, COL_PULSE_STATUS, COL_RENDER_DONE, COL_RENDER_START,
                                COL_SCHEDULED, COL_STARTED, NO_TIME, PULSE_NOT_ASKED, TIME_COLUMNS,
                                DropReason, Mode)
from controller.interfaces import ContentSource, RingRenderTarget
from controller.render.flip import FlipCounter
from controller.slot_serial import missed_slots, pulse_status_code
from vpigeon.errors import ModelError

#: decided slots whose record waits for its content (~34 s at 120 Hz)
DECIDED_CAPACITY = 4096
_PRIME_TIMEOUT_NS = 20_000_000_000
_MIN_GUARD_NS = 1_000_000
(_D_STARTED, _D_RENDER_START, _D_RENDER_DONE, _D_PRESENTED, _D_PULSE, _D_REASON, _D_PATCH,
 _D_STATUS, _D_SOURCE) = range(9)


class PipelinedStepper:
    """Steps one session's slots with content and frames prepared ahead.

    Parameters
    ----------
    loop : RigLoop
        Its ``clock``, ``target`` (a :class:`controller.interfaces.RingRenderTarget`),
        ``device`` and ``notifier``.
    run : SessionRun
        With ``content`` (a :class:`controller.interfaces.ContentSource`) and ``render_ahead``.
    """

    def __init__(self, loop, run):
        self.loop, self.run = loop, run
        self.content: ContentSource = run.content
        self.target: RingRenderTarget = loop.target
        self.K = int(run.render_ahead)
        self.K_closed = min(self.K, int(run.closedloop_render_ahead)) or self.K
        self.n_fbo = self.K + 1
        self.on_present = getattr(loop.device, "on_present", None)
        self.spin_ns = int(getattr(loop.clock, "spin_ns", 0))
        self.next_render = 0
        self.next_commit = 0
        self.fbo_slot = [-1] * self.n_fbo  # (n_fbo,) slot held by each framebuffer
        self.fbo_start_ns = [NO_TIME] * self.n_fbo
        self.fbo_done_ns = [NO_TIME] * self.n_fbo
        self.decided = np.full((DECIDED_CAPACITY, 9), NO_TIME, np.int64)  # (C, 9) per decided slot
        self.flips = FlipCounter(loop.target)
        self.missed_vblanks = 0  # of the frame presented last
        self.submit_ewma_ns = 1_000_000.0
        self.modes: dict[int, tuple] = {}  # request id -> (mode, seed, trial argument)

    # -- session ------------------------------------------------------------------------
    def prime(self) -> None:
        """Wait for the first K + 1 slots' content (closed loop: the first), render them, wait for the first frame."""
        loop, ring = self.loop, self.content.ring
        self.loop.target.start_ring(self.n_fbo)
        need = 1 if self.run.mode == Mode.CLOSEDLOOP.label else self.n_fbo  # closed loop: computed late
        need = need if self.run.stop_at is None else min(need, self.run.stop_at)
        deadline = loop.clock.now_ns() + _PRIME_TIMEOUT_NS
        while ring.produced < need:
            self.content.fill(0)
            self.content.poll()
            if loop.clock.now_ns() > deadline:
                raise ModelError(f"the content source computed {ring.produced} of the first {need} "
                                 "slots within 20 s", hint="the machine is overloaded or the model "
                                 "is too slow; try loop.render_ahead = 0 to compare")
            loop.clock.sleep_until_ns(loop.clock.now_ns() + 1_000_000)
        self._render_ahead(0, 2**62)
        loop.target.slot_ready(0, 2_000_000_000)

    def finish(self) -> None:
        """End of session: log what is decided (waiting up to 2 s for its content), stop the producer."""
        clock = self.loop.clock
        deadline = clock.now_ns() + 2_000_000_000
        while self.next_commit < self.run.k and clock.now_ns() < deadline:
            self.content.fill(self.next_commit)
            self._commit_ready()
            if self.next_commit < self.run.k:
                clock.sleep_until_ns(clock.now_ns() + 1_000_000)
        self.content.stop()

    def set_mode(self, mode: str, seed: int, trial, args: dict):
        from controller.loop import Pending
        behaviour = args.get("behaviour")
        request = self.content.set_mode(mode, seed, trial, behaviour)
        self.modes[request] = (mode, seed, args.get("trial"), behaviour)
        return Pending(request)  # answered by mode_applied() once the slot is known

    # -- one slot ---------------------------------------------------------------------------
    def step(self) -> None:
        run, loop = self.run, self.loop
        clock, k = loop.clock, run.k
        self.content.poll()
        self._take_applied()
        follows_batch = run.after_drop
        if self._dropped_batch(k, clock.now_ns()):
            return
        deadline = run.schedule.deadline_ns(k)
        guard = max(_MIN_GUARD_NS, int(2 * self.submit_ewma_ns)) + self.spin_ns
        if follows_batch:  # the slot after a drop batch is shown even if late (no cascade)
            self._render_ahead(k, 2**62, last=k)
        self._render_ahead(k, deadline - guard)
        if self.fbo_slot[k % self.n_fbo] != k:  # slot k itself is not drawn (closed loop: content comes late)
            latest = deadline - self.spin_ns - _MIN_GUARD_NS  # not drawing it is a certain drop
            if self._await_content(k, latest):
                self._render_ahead(k, latest, last=k)
        clock.sleep_until_ns(deadline)
        started = clock.now_ns()
        if 0 <= run.stall_at <= k:
            loop.stall(run, started)
        # a frame not finished at the deadline may still be shown within the drop threshold, as in the
        # serial loop (after a drop batch: within a period); later it is a logged drop
        wait_ns = run.schedule.period_ns if follows_batch else run.schedule.threshold_ns
        reason = self._readiness(k, max(0, deadline + wait_ns - clock.now_ns()))
        if reason == DropReason.NONE:
            last = self._present(k, started)
        else:
            self._decide(k, started, reason)
            run.dropped += 1
            last = started
        run.k = k + 1
        self._commit_ready()
        if self.missed_vblanks:
            self._drop_taken_vblanks(k + 1, last)
        self.content.fill(run.k)
        if loop.notifier is not None:
            loop.notifier.watchdog(last)

    def _await_content(self, k: int, until_ns: int) -> bool:
        """Wait (no spinning) until slot k's content exists or ``until_ns``; True when it came."""
        content, clock = self.content, self.loop.clock
        while content.ring.produced <= k:
            if clock.now_ns() >= until_ns or not content.wait_slot(k, until_ns):
                return content.ring.produced > k
        return True

    def _readiness(self, k: int, wait_ns: int) -> int:
        """Why slot k cannot be presented now (``NONE``: it can); waits up to ``wait_ns`` for its frame."""
        if self.content.ring.produced <= k:
            return DropReason.NO_CONTENT
        f = k % self.n_fbo
        if self.fbo_slot[f] != k or not self.loop.target.slot_ready(k, wait_ns):
            return DropReason.NOT_RENDERED
        return DropReason.NONE

    def _present(self, k: int, started: int) -> int:
        run, loop = self.run, self.loop
        patch = run.patch_on
        presented = loop.target.present_slot(k, patch)
        if self.on_present is not None:
            self.on_present(patch, presented)
        status = loop.device.send_pulse(k, presented)
        pulse = loop.clock.now_ns()
        if run.pulse_yield_ns:  # give this CPU to the kernel's work that carries the pulse (pty/USB flush)
            loop.clock.sleep_until_ns(pulse + run.pulse_yield_ns)
        d = self.decided[k % DECIDED_CAPACITY]
        f = k % self.n_fbo
        if self.fbo_done_ns[f] == NO_TIME:
            self.fbo_done_ns[f] = started
        d[_D_STARTED], d[_D_RENDER_START], d[_D_RENDER_DONE] = started, self.fbo_start_ns[f], self.fbo_done_ns[f]
        d[_D_PRESENTED], d[_D_PULSE], d[_D_REASON] = presented, pulse, DropReason.NONE
        d[_D_PATCH], d[_D_STATUS], d[_D_SOURCE] = patch, pulse_status_code(status), self.flips.source()
        self.missed_vblanks = self.flips.missed(k)
        run.patch_on = not patch
        run.presented += 1
        return pulse

    def _decide(self, k: int, started: int, reason: int) -> None:
        """Record a dropped slot's decision (its record is committed once its content exists)."""
        if k - self.next_commit >= DECIDED_CAPACITY:
            self._wait_for_content(k - DECIDED_CAPACITY + 1)
        d = self.decided[k % DECIDED_CAPACITY]
        d[:] = NO_TIME
        d[_D_STARTED], d[_D_REASON], d[_D_PATCH], d[_D_STATUS] = started, reason, 0, PULSE_NOT_ASKED
        d[_D_SOURCE] = 0  # PresentSource.NONE
        self.missed_vblanks = 0

    def _drop_taken_vblanks(self, first: int, now: int) -> None:
        """Drop the slots whose vblanks the late frame before them took (``MISSED_VBLANK``)."""
        run = self.run
        end = first + self.missed_vblanks
        for j in range(first, end if run.stop_at is None else min(end, run.stop_at)):
            self._decide(j, now, DropReason.MISSED_VBLANK)
            run.dropped += 1
            run.k = j + 1
            self._commit_ready()
        self.missed_vblanks = 0

    def _dropped_batch(self, k: int, now: int) -> bool:
        """Drop every slot from k on that is missed at ``now`` (one decision); True if any."""
        run = self.run
        batch = missed_slots(run, k, now)
        for j in batch:
            self._decide(j, now, DropReason.MISSED)
            run.dropped += 1
            run.k = j + 1
            self._commit_ready()
        if batch:
            self.content.fill(batch.stop)
        return len(batch) > 0

    # -- render ahead -----------------------------------------------------------------------
    def _render_ahead(self, k: int, until_ns: int, last: int | None = None) -> None:
        """Submit the frames of slots ``max(next, k) .. last`` (default ``k + K``) with content,
        until ``until_ns``."""
        clock, ring, target = self.loop.clock, self.content.ring, self.loop.target
        self._note_finished(k)
        j = max(self.next_render, k)
        last = k + self.K if last is None else last
        last = last if self.run.stop_at is None else min(last, self.run.stop_at - 1)
        while j <= last and j < ring.produced:
            t0 = clock.now_ns()
            i, f = j % ring.capacity, j % self.n_fbo
            if t0 >= until_ns or (ring.mode[i] == Mode.CLOSEDLOOP and j > k + self.K_closed):
                break
            if ring.camera[i]:  # head-tracked perspective: this slot's own camera
                target.set_camera(ring.view[i], ring.proj[i])
            target.render_slot(j, ring.world_pos_mm[i], ring.world_rot[i], ring.mode[i] == Mode.BLANK)
            self.fbo_slot[f], self.fbo_start_ns[f], self.fbo_done_ns[f] = j, t0, NO_TIME
            self.submit_ewma_ns += 0.1 * ((clock.now_ns() - t0) - self.submit_ewma_ns)
            j += 1
        self.next_render = j

    def _note_finished(self, k: int) -> None:
        """Timestamp the in-flight frames whose fence has signalled since the last look."""
        target, now = self.loop.target, None
        for j in range(k, self.next_render):
            f = j % self.n_fbo
            if self.fbo_slot[f] == j and self.fbo_done_ns[f] == NO_TIME and target.slot_ready(j):
                now = self.loop.clock.now_ns() if now is None else now
                self.fbo_done_ns[f] = now

    # -- records ----------------------------------------------------------------------------
    def _commit_ready(self) -> None:
        """Commit the decided slots whose content is in the ring, in order; release their rows."""
        run, ring = self.run, self.content.ring
        produced = ring.produced
        while self.next_commit < run.k and self.next_commit < produced:
            self._commit(self.next_commit)
            self.next_commit += 1
        ring.release(self.next_commit)

    def _commit(self, j: int) -> None:
        run, ring = self.run, self.content.ring
        i, d = j % ring.capacity, self.decided[j % DECIDED_CAPACITY]
        r = run.ring.slot()
        t, fl = run.ring.times[r], run.ring.flags[r]
        t[COL_FRAME], t[COL_MODEL_FRAME], t[COL_SCHEDULED] = j, ring.model_frame[i], run.schedule.deadline_ns(j)
        t[COL_STARTED], t[COL_POSE_READY] = d[_D_STARTED], ring.ready_ns[i]
        t[COL_RENDER_START], t[COL_RENDER_DONE] = d[_D_RENDER_START], d[_D_RENDER_DONE]
        t[COL_PRESENTED], t[COL_PULSE] = d[_D_PRESENTED], d[_D_PULSE]
        fl[COL_DROPPED], fl[COL_MODE], fl[COL_PATCH] = d[_D_REASON] != DropReason.NONE, ring.mode[i], d[_D_PATCH]
        fl[COL_DROP_REASON], fl[COL_PULSE_STATUS] = d[_D_REASON], d[_D_STATUS]
        fl[COL_PRESENT_SOURCE] = d[_D_SOURCE]
        run.ring.pose[r] = ring.pose[i]
        run.ring.world_pos_mm[r] = ring.world_pos_mm[i]
        run.ring.world_rot[r] = ring.world_rot[i]
        run.ring.track_int[r] = ring.track_int[i]
        run.ring.track_float[r] = ring.track_float[i]
        run.ring.commit()

    def _wait_for_content(self, slot: int) -> None:
        """Block until slot ``slot``'s content exists (only after a stall longer than the buffer)."""
        clock = self.loop.clock
        while self.content.ring.produced <= slot:
            self.content.fill(slot)
            self.content.poll()
            clock.sleep_until_ns(clock.now_ns() + 1_000_000)
        self._commit_ready()

    def _take_applied(self) -> None:
        applied, refused = self.content.applied, self.content.refused
        while applied:
            request, slot, model_step = applied.pop(0)
            mode, seed, trial_arg, behaviour = self.modes.pop(request)
            self.loop.mode_applied(request, slot, model_step, mode, seed, trial_arg, behaviour)
        while refused:
            request, error, hint = refused.pop(0)
            self.modes.pop(request, None)
            self.loop.mode_refused(request, error, hint)


assert len(TIME_COLUMNS) == 9  # _commit writes every time column
