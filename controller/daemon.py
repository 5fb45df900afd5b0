"""The rig daemon: opens the parts, serves the control socket, runs the loop.

:class:`Daemon` is ``vpigeon run``. Order of start-up (:func:`open_rig`): the
content process (or the runtime model, for the serial loop), the render target,
the sync device (each failure closes what is open and raises a
:class:`VPigeonError` that says what to do), the control socket, the real-time
layout (:mod:`controller.realtime`), ``READY=1``.
SIGTERM / SIGINT queue a ``shutdown``: the current slot finishes, the session
log is flushed and closed, the device gets STOP (outputs low), ``STOPPING=1``
is sent and the process exits 0.
"""

from __future__ import annotations

import dataclasses
import logging
import signal
import sqlite3
import sys
import threading
import time

from controller.clock import MonotonicClock, VsyncClock
from controller.config import RigConfig
from controller.control import ControlServer
from controller.loop import RigLoop
from controller.parts import (ModelShape, apply_calibration, close_on_window_close, head_camera_factory,
                              live_track, open_content, open_device, open_target, open_tracker)
from controller.realtime import enter_realtime, leave_realtime
from controller.sdnotify import SdNotifier
from controller.session_factory import SessionFactory
from controller.session_read import summarize, verdict_line
from controller.startup_report import report_startup
from vpigeon.errors import VPigeonError

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class Rig:
    """The opened parts of a rig and the loop over them (:func:`open_rig`)."""

    clock: object
    model: object  # RuntimeModel, or a ModelShape when the model runs in the content process
    content: object  # content source (None: the serial loop)
    target: object
    device: object
    factory: SessionFactory
    loop: RigLoop
    calibration: dict  # JSON-ready calibration record (empty without a calibration file)


def open_rig(cfg: RigConfig, notifier=None, parts: list | None = None, wrap_model=None) -> Rig:
    """Open the parts in the order of the real-time layout (``vpigeon run`` and ``vpigeon bench``).

    The tracker process (closed loop) and the content process first (they start
    before any GL context or device thread exists), then the render target (llvmpipe starts its threads here), the
    calibration, the sync device. ``parts`` collects what was opened, in order,
    so the caller closes it even when a later part fails; ``wrap_model`` wraps
    an in-process model (benchmark probes).
    """
    parts = [] if parts is None else parts
    spin_ns = cfg.loop.spin_us * 1000
    period_ns = int(1e9 / cfg.display.refresh_hz)
    clock = (VsyncClock(lead_ns=3 * period_ns // 4, spin_ns=spin_ns) if cfg.display.target == "window"
             else MonotonicClock(spin_ns))
    camera = head_camera_factory(cfg)  # checked before anything starts
    tracker = open_tracker(cfg)  # before the content process, which maps its sample buffer
    if tracker is not None:
        parts.append(tracker)
    model, content = open_content(cfg, clock, tracker)
    if content is not None:
        parts.append(content)
    if wrap_model is not None and not isinstance(model, ModelShape):  # the model is in this process
        model = wrap_model(model)
    target = open_target(cfg, clock)
    parts.append(target)
    calibration = apply_calibration(cfg, target)
    device = open_device(cfg)
    parts.append(device)
    factory = SessionFactory(cfg, model, device, calibration, content=content,
                             track=live_track(cfg, tracker, clock), tracker=tracker,
                             camera=camera)
    if content is not None and getattr(content, "engine_factory", True) is None:
        content.engine_factory = factory.engine  # inline content: engines built here
    loop = RigLoop(clock, target, device, factory, factory.resolve_mode, notifier)
    close_on_window_close(target, loop)
    return Rig(clock, model, content, target, device, factory, loop, calibration)


#: warn while more than this fraction of the frames of the last window were dropped
DROP_WARN_FRACTION = 0.001
DROP_WARN_WINDOW_S = 10.0


class DropWindow:
    """Drops over the last ``window_s`` seconds of a session, for a warning while they exceed a fraction."""

    def __init__(self, fraction: float, window_s: float):
        self.fraction, self.window_s = fraction, window_s
        self._session, self._t0, self._frames0, self._dropped0 = None, 0.0, 0, 0

    def update(self, now_s: float, session, frames: int, dropped: int) -> str | None:
        """Feed the loop's counters; returns a warning text once per window when drops exceed it."""
        if session != self._session:
            self._session, self._t0, self._frames0, self._dropped0 = session, now_s, frames, dropped
            return None
        if now_s - self._t0 < self.window_s:
            return None
        n, d = frames - self._frames0, dropped - self._dropped0
        self._t0, self._frames0, self._dropped0 = now_s, frames, dropped
        if n > 0 and d > self.fraction * n:
            return (f"dropping frames: {d} of the last {n} slots ({100 * d / n:.2f} %, above "
                    f"{100 * self.fraction:.1f} %); see `vpigeon session summary` and docs/performance.md")
        return None


class Daemon:
    """``vpigeon run``: one process, one loop (in the calling thread).

    Parameters
    ----------
    cfg : RigConfig
    seconds : float, optional
        Run the autostarted session for this long, then shut down.
    environ : mapping, optional
        For ``NOTIFY_SOCKET`` / ``WATCHDOG_USEC`` (default ``os.environ``).
    """

    def __init__(self, cfg: RigConfig, seconds: float | None = None, environ=None):
        self.cfg, self.seconds = cfg, seconds
        self.notifier = SdNotifier(environ)
        self.parts: list = []
        self.loop: RigLoop | None = None
        self.device = None
        self.control: ControlServer | None = None
        self._status_stop = threading.Event()
        self.exit_code = 0
        self._reported = 0
        self.verdicts: list[str] = []  # one verdict line per session that ended
        self._tracker_reported = False

    def _open(self) -> None:
        cfg = self.cfg
        rig = open_rig(cfg, self.notifier, self.parts)
        self.device, self.factory, self.loop = rig.device, rig.factory, rig.loop
        try:
            self.control = ControlServer(cfg.control.socket, self.loop).start()
        except OSError as exc:
            raise VPigeonError(f"cannot open the control socket {cfg.control.socket} ({exc})",
                               hint="set control.socket in the rig config to a writable path "
                                    "shorter than 108 bytes") from None
        self.factory.extra_meta["rig"] = report_startup(cfg, rig.model, rig.target, rig.device,
                                                        rig.calibration)

    def run(self) -> int:
        """Run until shutdown; returns the exit code (0 on a clean stop)."""
        try:
            self._open()
        except BaseException:
            self._close()
            raise
        r = self.cfg.realtime
        rt = enter_realtime(r.fifo_priority, r.cpu, r.mlockall, r.gc_freeze, r.switch_interval_us,
                            r.kernel_workers_priority)
        self.factory.extra_meta["realtime"] = rt.as_dict()
        restore = self._install_signals()
        status = threading.Thread(target=self._status_loop, name="vpigeon-status", daemon=True)
        try:
            self.notifier.ready(f"idle; control socket {self.cfg.control.socket}")
            status.start()
            if self.cfg.session.autostart or self.seconds:
                args = {"mode": self.cfg.session.mode, "seed": self.cfg.session.seed}
                if self.seconds:
                    args["seconds"] = self.seconds
                self.loop.submit("start", args, self._check_autostart)
            self._run_loop()
        finally:
            self.notifier.stopping()
            leave_realtime(rt)
            restore()
            self._close()
            self._report_ended_sessions()
        return self.exit_code

    def _run_loop(self) -> None:
        try:
            self.loop.run()
        except Exception as exc:
            run = self.loop.run_
            if run is not None:
                run.event("error", {"type": type(exc).__name__, "message": str(exc)})
            logger.error("rig loop failed at frame %s: %s", getattr(run, "k", "-"), exc)
            raise

    def _check_autostart(self, reply: dict) -> None:
        if not reply.get("ok"):
            logger.error("autostart failed: %s", reply.get("error"))
            print(f"error: session start failed: {reply.get('error')}", file=sys.stderr)
            if reply.get("hint"):
                print(f"hint: {reply['hint']}", file=sys.stderr)
            self.exit_code = 2
            self.loop.submit("shutdown")

    def _install_signals(self):
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        def on_signal(signum, frame):
            self.loop.submit("shutdown", {"signal": signal.Signals(signum).name})
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        return lambda: [signal.signal(s, h) for s, h in old.items()]

    def _status_loop(self) -> None:
        last_frame, last_t = 0, time.monotonic()
        window = DropWindow(DROP_WARN_FRACTION, DROP_WARN_WINDOW_S)
        while not self._status_stop.wait(1.0):
            st = self.loop.status()
            now = time.monotonic()
            frame = st.get("frame", 0)
            fps = max(0, frame - last_frame) / (now - last_t)
            last_frame, last_t = frame, now
            self.notifier.status(f"{st['state']} mode={st.get('mode', '-')} fps={fps:.1f} "
                                 f"frames={frame} drops={st.get('dropped', 0)}")
            warning = window.update(now, st.get("session"), frame, st.get("dropped", 0))
            if warning:
                logger.warning("%s", warning)
            self._report_ended_sessions()
            self._check_tracker()

    def _check_tracker(self) -> None:
        """Say once when the tracker process has ended (closed-loop slots then fall back to the gait)."""
        tracker = getattr(self.factory, "tracker", None)
        if tracker is None or self._tracker_reported or tracker.alive():
            return
        self._tracker_reported = True
        logger.error("the tracker process for %s ended (exit %s); closed-loop slots fall back to the "
                     "open-loop gait; restart the daemon", tracker.url, tracker.proc.poll())

    def _report_ended_sessions(self) -> None:
        """Log the verdict line of each session that ended since the last call (off the loop thread)."""
        while self._reported < len(self.loop.ended_sessions):
            path = self.loop.ended_sessions[self._reported]
            self._reported += 1
            if not path:
                continue
            try:
                line = verdict_line(summarize(path))
            except (VPigeonError, OSError, sqlite3.Error) as exc:
                logger.warning("session %s: no verdict (%s)", path, exc)
                continue
            self.verdicts.append(line)
            logger.log(logging.INFO if line.startswith("OK") else logging.WARNING,
                       "session %s: %s", path, line)

    def _close(self) -> None:
        self._status_stop.set()
        if self.loop is not None:  # a fault mid-session
            self.loop.close_after_fault()
        if self.control is not None:
            self.control.close()
        for part in reversed(self.parts):  # device first: STOP, outputs low
            try:
                part.close()
            except Exception as exc:  # closing must go on: each part ends in its safe state
                logger.error("closing %s failed: %s", type(part).__name__, exc)
        self.parts.clear()
        self.notifier.close()
