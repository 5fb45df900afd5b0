"""Closed-loop test fixtures on the fake clock.

- :class:`ScheduledBuffer`: a :class:`SampleBuffer` (in a bytearray) that, whenever
  it is read, first publishes every sample of a real ``sim://`` schedule that has
  arrived by the fake clock's time, through the real :class:`SampleScreen` (the
  tracker process with no delay of its own); ``pause(from_ns, to_ns)`` silences it.
- :class:`PathTrack`: the live bird's exact path pose at each slot's time (for
  behaviour tests that must not depend on sampling).
- :func:`make_closedloop_rig`: the pipelined rig of ``test_loop_helpers`` with a
  tracking input.
"""

from __future__ import annotations

import numpy as np

from controller.records import TCOL_DEVICE, TCOL_POSE, TCOL_READ, TCOL_RECEIVE, TCOL_SEQ, TCOL_STATE, TrackState
from controller.tracking.buffer import SampleBuffer, buffer_nbytes
from controller.tracking.poses import RigidTransform
from controller.tracking.screen import SampleScreen
from controller.tracking.sim import SimSource
from helpers.loop import RecordingDevice, RingTarget, WalkModel

LOST_AFTER_NS = 250_000_000


class ScheduledBuffer(SampleBuffer):
    def __init__(self, url: str, clock, t0_ns: int, n: int = 20_000, transform=None):
        super().__init__(bytearray(buffer_nbytes()))
        self.clock = clock
        self.samples = SimSource(url).schedule(n, t0_ns)
        self.screen = SampleScreen(transform or RigidTransform.identity())
        self.next = 0
        self.paused = (0, 0)

    def pause(self, from_ns: int, to_ns: int) -> None:
        self.paused = (from_ns, to_ns)

    def _pump(self) -> None:
        now = self.clock.t_ns
        while self.next < len(self.samples) and self.samples[self.next].receive_ns <= now:
            s = self.samples[self.next]
            self.next += 1
            self.count("received")
            if s.values is None or self.paused[0] <= s.receive_ns < self.paused[1]:
                continue
            rejected = self.screen.check(s)
            if rejected is not None:
                self.count(rejected)
                continue
            self.publish(s.index, s.device_ns, s.receive_ns, self.screen.world)
            self.count("accepted")

    def read_into(self, ints, pose):
        self._pump()
        return super().read_into(ints, pose)


class PathTrack:
    """The exact pose of a ``sim://`` path at slot k's time (``k / fps``), always TRACKING."""

    def __init__(self, url: str, fps: float = 120.0):
        self.path, self.fps = SimSource(url).path, fps

    def read(self, k, track_int, track_float):
        pos, q = self.path.pose(k / self.fps)
        track_int[TCOL_STATE], track_int[TCOL_SEQ] = TrackState.TRACKING, k + 1
        track_int[TCOL_DEVICE] = track_int[TCOL_RECEIVE] = track_int[TCOL_READ] = 0
        track_float[TCOL_POSE] = np.concatenate([pos, q])
        return TrackState.TRACKING


def make_closedloop_rig(url: str = "sim://circle?rate_hz=200&latency_ms=2", table=None, model=None,
                        render_ahead: int = 2, closed_render_ahead: int = 1):
    """A pipelined RigLoop on fakes with a tracking input fed by a sim schedule.

    Returns (loop, runs, target, device, clock, content, buffer).
    """
    from controller import config
    from controller.clock import FakeClock
    from controller.content_ring import InlineContent
    from controller.loop import RigLoop
    from controller.session_factory import SessionFactory
    from controller.tracking.live import LiveTrack

    table = dict(table or {})
    table.setdefault("loop", {}).update(render_ahead=render_ahead, content="inline")
    table.setdefault("tracking", {}).update(url=url, render_ahead=closed_render_ahead, allow_uncalibrated=True)
    cfg = config.from_dict(table)
    clock = FakeClock()
    buffer = ScheduledBuffer(url, clock, clock.t_ns)
    track = LiveTrack(buffer, int(cfg.tracking.lost_after_ms * 1e6), clock)
    target, device = RingTarget(clock), RecordingDevice()
    content = InlineContent(None, cfg.loop.content_ring, cfg.loop.content_ahead, clock)
    factory = SessionFactory(cfg, model or WalkModel(), device, with_log=False, content=content, track=track)
    content.engine_factory = factory.engine
    runs = []

    def open_session(args, now_ns):
        run = factory(args, now_ns)
        runs.append(run)
        return run

    loop = RigLoop(clock, target, device, open_session, factory.resolve_mode)
    return loop, runs, target, device, clock, content, buffer
