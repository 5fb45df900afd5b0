"""Test fixtures implementing the runtime Protocols (clock is controller.clock.FakeClock).

- :class:`WalkModel`: a small deterministic ``FrameModel`` (seeded PCG64 noise
  on a forward walk) for loop unit tests that must not depend on a bundle.
- :class:`RecordingTarget`: a ``RenderTarget`` that records what it was asked
  to draw; ``present()`` returns the fake clock's time.
- :class:`RecordingDevice`: a ``SyncDevice`` that records pulses.
The integration tests use the real RuntimeModel, headless target and sim device.
"""

from __future__ import annotations

import numpy as np

BASE_FRAME = np.array([2.0, 0.0, 250.0, 0.0, 0.0, 0.0,
                       60.0, 0.0, 80.0, 0.0, 0.2, 0.0,
                       0.0, 30.0, -250.0, 0.0, 0.0, 0.0,
                       0.0, -30.0, -250.0, 0.0, 0.0, 0.0], dtype=np.float32)


class WalkModel:
    fps = 120.0
    order = 12

    def __init__(self):
        self.rng = np.random.Generator(np.random.PCG64(0))
        self.noise = np.zeros(24)
        self.resets = []

    def reset(self, seed, history):
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.resets.append((seed, None if history is None else history.copy()))

    def step_generate(self, out):
        self.rng.standard_normal(out=self.noise)
        self.noise *= 0.01
        np.add(BASE_FRAME, self.noise, out=out, casting="unsafe")
        out[3] = 0.02 * self.noise[3]

    def step_fillin(self, partial, known, out):
        np.copyto(out, BASE_FRAME)
        np.copyto(out, partial, where=known)


class RecordingTarget:
    def __init__(self, clock, size_px=(64, 48)):
        self.clock = clock
        self.size_px = size_px
        self.draws = []  # (kind, photodiode_on)
        self.keep_poses = False
        self.poses = []

    def set_camera(self, view, proj):
        pass

    def set_gamma_lut(self, lut):
        pass

    def draw(self, pos_mm, rot, photodiode_on):
        if self.keep_poses:
            self.poses.append(pos_mm.copy())
            self.draws.append(("pigeon", photodiode_on))

    def draw_blank(self, photodiode_on):
        if self.keep_poses:
            self.draws.append(("blank", photodiode_on))

    def present(self):
        return self.clock.now_ns()

    def read_pixels(self):
        return np.zeros((self.size_px[1], self.size_px[0], 3), np.uint8)

    def close(self):
        pass


class RecordingDevice:
    def __init__(self, n=100_000):
        self.pulses = np.zeros(n, dtype=np.int64)
        self.count = 0
        self.closed = False

    def send_pulse(self, frame_id, presented_ns=-1):
        self.pulses[self.count] = frame_id
        self.count += 1

    def close(self):
        self.closed = True


def make_rig(table=None, model=None, clock=None, with_log=False, tmp_path=None):
    """A RigLoop on fakes; returns (loop, runs, target, device, clock).

    ``runs`` collects every SessionRun the factory opened (to inspect rings).
    """
    from controller import config
    from controller.clock import FakeClock
    from controller.session_factory import SessionFactory

    table = table or {}
    if tmp_path is not None:
        table.setdefault("session", {})["log_dir"] = str(tmp_path)
    cfg = config.from_dict(table)
    clock = clock or FakeClock()
    model = model or WalkModel()
    target, device = RecordingTarget(clock), RecordingDevice()
    factory = SessionFactory(cfg, model, device, with_log=with_log)
    loop, runs = _recording_loop(clock, target, device, factory)
    return loop, runs, target, device, clock


def _recording_loop(clock, target, device, factory):
    """A RigLoop whose sessions are collected in ``runs`` (to inspect their rings): (loop, runs)."""
    from controller.loop import RigLoop
    runs = []

    def open_session(args, now_ns):
        run = factory(args, now_ns)
        runs.append(run)
        return run

    return RigLoop(clock, target, device, open_session, factory.resolve_mode), runs


def ring_rows(run):
    """(times (n, 8), flags (n, 3), pose (n, 24), world_pos (n, 4, 3)) of a run without a log."""
    n = run.ring.written
    assert n <= run.ring.capacity
    r = run.ring
    return r.times[:n].copy(), r.flags[:n].copy(), r.pose[:n].copy(), r.world_pos_mm[:n].copy()


class RingTarget(RecordingTarget):
    """A ``RecordingTarget`` with the render-ahead ring (``start_ring`` ... ``present_slot``).

    A submitted frame is finished ``raster_ns`` of fake time after its
    submission (``raster_ns_for(slot)`` overrides it per slot); ``presented``
    lists ``(slot, patch_on, pos (4, 3))`` of each presented frame.
    """

    def __init__(self, clock, size_px=(64, 48), raster_ns=2_000_000):
        super().__init__(clock, size_px)
        self.raster_ns = raster_ns
        self.raster_ns_for = None
        self.n = 0
        self.presented = []

    def start_ring(self, n):
        self.n = n
        self.slot_of = [-1] * n
        self.done_at = [0] * n
        self.pos = [np.zeros((4, 3), np.float32) for _ in range(n)]

    def render_slot(self, slot, pos_mm, rot, blank):
        i = slot % self.n
        raster = self.raster_ns if self.raster_ns_for is None else self.raster_ns_for(slot)
        self.slot_of[i], self.done_at[i] = slot, self.clock.t_ns + raster
        np.copyto(self.pos[i], pos_mm)

    def slot_ready(self, slot, timeout_ns=0):
        i = slot % self.n
        if self.slot_of[i] != slot:
            return False
        if self.clock.t_ns < self.done_at[i] <= self.clock.t_ns + timeout_ns:
            self.clock.t_ns = self.done_at[i]  # waited for it
        return self.clock.t_ns >= self.done_at[i]

    def present_slot(self, slot, patch_on):
        i = slot % self.n
        assert self.slot_of[i] == slot and self.clock.t_ns >= self.done_at[i]
        if self.keep_poses:
            self.presented.append((slot, patch_on, self.pos[i].copy()))
        return self.clock.now_ns()


def make_pipelined_rig(table=None, model=None, clock=None, render_ahead=2, raster_ns=2_000_000):
    """A RigLoop running the pipelined stepper on fakes (inline content in the loop thread).

    Returns (loop, runs, target, device, clock, content).
    """
    from controller import config
    from controller.clock import FakeClock
    from controller.content_ring import InlineContent
    from controller.session_factory import SessionFactory

    table = dict(table or {})
    table.setdefault("loop", {}).update(render_ahead=render_ahead, content="inline")
    cfg = config.from_dict(table)
    clock = clock or FakeClock()
    model = model or WalkModel()
    target, device = RingTarget(clock, raster_ns=raster_ns), RecordingDevice()
    content = InlineContent(None, cfg.loop.content_ring, cfg.loop.content_ahead, clock)
    factory = SessionFactory(cfg, model, device, with_log=False, content=content)
    content.engine_factory = factory.engine
    loop, runs = _recording_loop(clock, target, device, factory)
    return loop, runs, target, device, clock, content
