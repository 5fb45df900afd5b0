"""The content process: the model steps in its own process (its own GIL), ahead of the display.

:class:`ContentProcess` (the loop's side) starts ``python -m
controller.content_proc`` with three inherited file descriptors: a ``memfd``
holding the :class:`controller.content_ring.ContentRing`, one end of a
``socketpair`` for commands and replies (:mod:`multiprocessing.connection`
framing), and an ``eventfd`` the loop writes when it has consumed slots.
The child builds the runtime model and the content engine from the rig
config. It paces itself by the display schedule, not by the loop: once the
loop has anchored the session (``anchor``), it keeps every slot due within
``lead`` slots from now computed (bounded by the ring's capacity), and waits
(``select`` on the socket and the eventfd, with a timeout at the next slot's
time) otherwise. So a stalled loop does not stall the content: when the loop
resumes, the content of the slots it dropped is already there. Before the
anchor it keeps ``lead`` slots past what the loop has consumed. Between two slots it applies
commands, so a mode change takes effect at the next slot it computes, about
``lead`` slots ahead; it answers with that slot, which the loop logs (replay
applies the change at the same slot).

Commands (tuples): ``("start", generation, mode, seed, trial_path, behaviour)``,
``("anchor", t0_ns, rate_hz)``, ``("mode", request_id, mode, seed, trial_path, behaviour)``,
``("stop",)``, ``("close",)``.
Replies: ``("ready", info)``, ``("started", generation)``,
``("applied", request_id, slot, model_step)``, ``("refused", request_id, message,
hint)`` (the mode change could not be made, e.g. its trial is unreadable now; the
previous mode goes on), ``("error", message, hint)`` (the content stopped: a fault).

Closed loop: the child also maps the tracker's sample buffer (a fourth
inherited fd, :mod:`controller.tracking.proc`) and computes a closed-loop slot
only ``tracking.content_lead_us`` before its deadline, reading the newest
sample right before it; between slots it computes model frames ahead
(``ContentEngine.prefetch``) when the next slot is not due within 1.5 model
steps (always when none is queued), so the slot itself costs only the integration. After each slot it
writes a second eventfd, on which the loop waits for a slot it needs now.

The child runs at the real-time role ``content`` (:mod:`controller.realtime`)
when the rig config asks for a real-time layout; its garbage collector is
frozen and off, as in the loop process.
"""

from __future__ import annotations

import gc
import mmap
import os
import pickle
import select
import sys
import time
from multiprocessing.connection import Connection

from controller import child_proc
from controller.content_ring import ContentRing, ring_nbytes
from controller.records import Mode
from vpigeon.errors import ModelError, VPigeonError

_START_TIMEOUT_S = 60.0


class ContentProcess:
    """The loop's handle on the content process (same seam as :class:`InlineContent`).

    Parameters
    ----------
    cfg : RigConfig
        The child builds its model and engine from it (pickled to the child).
    capacity : int
        Ring slots (the most the child may be ahead of the loop, e.g. during a stall).
    lead : int
        Slots the child keeps computed ahead of the display schedule.
    realtime : dict or None
        ``{"priority": int, "cpus": list}`` for the child (None: ordinary scheduling).
    tracker_fd : int
        The tracker's sample-buffer memfd (closed loop), or -1.
    """

    def __init__(self, cfg, capacity: int, lead: int, realtime: dict | None = None, tracker_fd: int = -1):
        self.capacity = int(capacity)
        self._memfd = os.memfd_create("vpigeon-content", os.MFD_CLOEXEC)
        os.ftruncate(self._memfd, ring_nbytes(self.capacity))
        self._map = mmap.mmap(self._memfd, ring_nbytes(self.capacity))
        self.ring = ContentRing(self._map, self.capacity)
        self._wake = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._published = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self.proc, self.conn = child_proc.spawn(
            "controller.content_proc", (self._memfd, self._wake, self._published, tracker_fd),
            (str(self.capacity), str(int(lead))))
        self.conn.send((cfg, realtime))
        self.info = self._expect("ready", _START_TIMEOUT_S)[1]
        self._generation = 0
        self._next_request = 0
        self.applied: list = []  # (request id, slot, model step)
        self.refused: list = []  # (request id, error, hint)

    # -- the seam the loop uses --------------------------------------------------
    def start(self, mode: str, seed: int, trial, behaviour: str | None = None) -> None:
        """New session from slot 0 (waits until the child has reset the ring)."""
        self._generation += 1
        self._send(("start", self._generation, mode, int(seed), _trial_path(trial), behaviour))
        self._expect("started", 10.0)

    def anchor(self, t0_ns: int, rate_hz: float) -> None:
        """The session's slot 0 is due at ``t0_ns``: from now on the child paces by the schedule."""
        self._send(("anchor", int(t0_ns), float(rate_hz)))

    def set_mode(self, mode: str, seed: int, trial, behaviour: str | None = None) -> int:
        """Ask for a mode change at the next slot the child computes; returns a request id.

        The slot it applied at arrives later: :meth:`poll` -> ``applied``.
        """
        self._next_request += 1
        self._send(("mode", self._next_request, mode, int(seed), _trial_path(trial), behaviour))
        self.fill(0)
        return self._next_request

    def poll(self) -> None:
        """Take the child's replies (non-blocking); ``applied`` collects ``(request, slot, step)``."""
        while self.conn.poll(0):
            self._handle(self._recv())

    def fill(self, next_slot: int) -> None:
        """Wake the child: slots were consumed (it keeps its lead by the schedule by itself)."""
        try:
            os.eventfd_write(self._wake, 1)
        except BlockingIOError:
            pass

    def wait_slot(self, slot: int, until_ns: int) -> bool:
        """Sleep until the child has written ``slot`` or ``until_ns`` (host monotonic); True when it has."""
        while self.ring.produced <= slot:
            timeout_s = (until_ns - time.monotonic_ns()) * 1e-9
            if timeout_s <= 0:
                return False
            select.select([self._published], [], [], timeout_s)
            try:
                os.eventfd_read(self._published)
            except BlockingIOError:
                pass
        return True

    def stop(self) -> None:
        self._send(("stop",))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        """Stop the child (a clean ``close``, then SIGKILL after 2 s); free the ring."""
        child_proc.stop(self.proc, self.conn)
        for fd in (self._wake, self._published, self._memfd):
            os.close(fd)
        self.ring = None
        try:
            self._map.close()
        except BufferError:
            pass  # arrays still view the ring; the mapping goes with the last of them

    # -- messages --------------------------------------------------------------------
    def _send(self, msg) -> None:
        try:
            self.conn.send(msg)
        except OSError:
            self._died()

    def _died(self):
        raise ModelError(f"the content process (pid {self.proc.pid}) died (exit {self.proc.poll()})",
                         hint="see the log above for its error; restart the daemon") from None

    def _recv(self):
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            self._died()

    def _handle(self, reply) -> None:
        if reply[0] == "applied":
            self.applied.append(tuple(reply[1:]))
        elif reply[0] == "refused":
            self.refused.append(tuple(reply[1:]))
        elif reply[0] == "error":
            raise ModelError(f"content process: {reply[1]}", hint=reply[2])

    def _expect(self, kind: str, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.conn.poll(min(0.5, max(deadline - time.monotonic(), 0.0))):
                reply = self._recv()
                if reply[0] == kind:
                    return reply
                self._handle(reply)
            elif self.proc.poll() is not None:
                self._recv()  # raises: the child is gone
        raise ModelError(f"the content process did not answer {kind!r} within {timeout_s:g} s",
                         hint="the machine may be overloaded; restart the daemon")


def _trial_path(trial) -> str | None:
    return None if trial is None else str(trial.source)


# -- the child --------------------------------------------------------------------------
class _Worker:
    """Child side: the engine, the ring, the command socket."""

    def __init__(self, conn: Connection, ring: ContentRing, wake_fd: int, lead: int, published_fd: int,
                 tracker_fd: int):
        self.conn, self.ring, self.wake_fd, self.lead = conn, ring, wake_fd, int(lead)
        self.published_fd = published_fd
        self.schedule = None
        cfg, realtime = conn.recv()
        self.closed_lead_ns = int(cfg.tracking.content_lead_us) * 1000
        self.step_ewma_ns = 3_000_000.0  # a model step, for the prefetch rule
        from controller.clock import MonotonicClock
        from controller.parts import open_model
        from controller.session_factory import SessionFactory
        self.priority, self.role = (int(realtime.get("priority", 0)) if realtime else 0), "content"
        if realtime:
            from controller.realtime import apply_role
            apply_role(self.role, self.priority, realtime.get("cpus"))
        self.clock = MonotonicClock()
        from controller.parts import head_camera_factory
        self.factory = SessionFactory(cfg, open_model(cfg), None, with_log=False,
                                      track=self._track(cfg, tracker_fd), camera=head_camera_factory(cfg))
        self.engine = None
        self.running = True
        gc.collect()
        gc.freeze()
        gc.disable()
        conn.send(("ready", {"fps": self.factory.model_fps, "order": self.factory.order,
                             "pid": os.getpid()}))

    def _track(self, cfg, tracker_fd: int):
        """The live tracking input over the tracker's buffer (None without a tracker)."""
        if tracker_fd < 0:
            return None
        from controller.tracking.buffer import SampleBuffer, buffer_nbytes
        from controller.tracking.live import LiveTrack
        buffer = SampleBuffer(mmap.mmap(tracker_fd, buffer_nbytes()))
        return LiveTrack(buffer, int(cfg.tracking.lost_after_ms * 1e6), self.clock)

    def _trial(self, path):
        from controller.trial import load_trial
        return None if path is None else load_trial(path)

    def command(self, msg) -> None:
        kind = msg[0]
        if kind == "start":
            _, generation, mode, seed, trial, behaviour = msg
            self.engine, self.schedule = self.factory.engine(), None
            self.engine.set_mode(mode, seed, self._trial(trial), behaviour)
            self._follow_mode()
            self.ring.reset(generation)
            self.conn.send(("started", generation))
        elif kind == "anchor":
            from controller.schedule import FrameSchedule
            self.schedule = FrameSchedule(msg[1], msg[2])
        elif kind == "mode":
            _, request, mode, seed, trial, behaviour = msg
            try:
                loaded = self._trial(trial)
            except VPigeonError as exc:  # e.g. the trial changed or vanished since it was checked
                self.conn.send(("refused", request, str(exc), exc.hint))
                return
            self.engine.set_mode(mode, seed, loaded, behaviour)
            self._follow_mode()
            self.conn.send(("applied", request, self.ring.produced, self.engine.steps))
        elif kind == "stop":
            self.engine = None
        elif kind == "close":
            self.running = False

    def _follow_mode(self) -> None:
        """With the real-time layout on: SCHED_FIFO above the rasterisers while in closed-loop mode
        (a 6 ms lead), SCHED_OTHER at a high weight otherwise (controller/realtime.py ``LAYOUT``)."""
        role = "content_closedloop" if self.engine.mode == Mode.CLOSEDLOOP else "content"
        if self.priority > 0 and role != self.role:
            from controller.realtime import apply_role
            apply_role(role, self.priority)
            self.role = role

    def _wanted(self, now_ns: int) -> int:
        """Slots that should exist now: those due within ``lead`` slots (before the anchor:
        ``lead`` past the loop's consumption), within the ring's room. Closed loop: those due
        within ``content_lead_us`` (before the anchor: the next one only)."""
        ring = self.ring
        room = ring.consumed + ring.capacity
        ahead = 1 if self.engine is not None and self.engine.mode == Mode.CLOSEDLOOP else self.lead
        if self.schedule is None:
            return min(room, ring.consumed + ahead)
        due = self.schedule.slots_due_by(now_ns + self._lead_ns())
        return min(room, max(due, ahead))

    def _lead_ns(self) -> int:
        """How long before its deadline the next slot is computed (closed loop: just before it)."""
        if self.engine is not None and self.engine.mode == Mode.CLOSEDLOOP:
            return self.closed_lead_ns
        return self.lead * self.schedule.period_ns

    def _next_due_ns(self) -> int:
        return self.schedule.deadline_ns(self.ring.produced) - self._lead_ns()

    def _timeout_s(self) -> float:
        """Until the next slot is wanted by the schedule (0.1 s at most)."""
        if self.engine is None or self.schedule is None:
            return 0.1
        return min(0.1, max(0.0, (self._next_due_ns() - self.clock.now_ns()) * 1e-9))

    def _prefetch(self) -> bool:
        """Compute a closed-loop model frame ahead: always into an empty queue (the next slot would
        need it anyway), else only if the next slot is not due within 1.5 model steps."""
        engine = self.engine
        if engine is None or self.schedule is None or engine.mode != Mode.CLOSEDLOOP:
            return False
        t0 = self.clock.now_ns()
        if engine.queued and self._next_due_ns() - t0 < 1.5 * self.step_ewma_ns:
            return False
        if not engine.prefetch():
            return False
        self.step_ewma_ns += 0.1 * ((self.clock.now_ns() - t0) - self.step_ewma_ns)
        return True

    def run(self) -> None:
        while self.running:
            while self.conn.poll(0):
                self._guarded(self.command, self.conn.recv())
            if self.engine is not None and self.ring.produced < self._wanted(self.clock.now_ns()):
                k = self.ring.produced
                self._guarded(self.engine.advance_to_slot, k)
                if self.engine is not None:
                    self.ring.write(k, self.engine, self.clock.now_ns())
                    os.eventfd_write(self.published_fd, 1)
                continue
            if self._prefetch():
                continue
            select.select([self.conn.fileno(), self.wake_fd], [], [], self._timeout_s())
            try:
                os.eventfd_read(self.wake_fd)
            except BlockingIOError:
                pass

    def _guarded(self, fn, *args) -> None:
        try:
            fn(*args)
        except VPigeonError as exc:
            self.engine = None
            self.conn.send(("error", str(exc), exc.hint))
        except Exception as exc:  # a model fault: report it, stop computing
            self.engine = None
            self.conn.send(("error", f"{type(exc).__name__}: {exc}", "restart the daemon"))


def main(argv: list[str]) -> int:
    memfd, wake_fd, published_fd, tracker_fd, sock_fd, capacity, lead = (int(a) for a in argv)
    buf = mmap.mmap(memfd, ring_nbytes(capacity))
    conn = Connection(sock_fd)
    try:
        _Worker(conn, ContentRing(buf, capacity), wake_fd, lead, published_fd, tracker_fd).run()
    except (EOFError, OSError, pickle.UnpicklingError):
        return 0  # the loop went away: nothing to do
    except VPigeonError as exc:
        conn.send(("error", str(exc), exc.hint))
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
