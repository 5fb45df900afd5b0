"""The rig daemon: opens the parts, serves the control socket, runs the loop.

:func:`run_daemon` is ``vpigeon run``. Order of start-up: runtime model, render
target, sync device (each failure closes what is open and raises a
:class:`VPigeonError` that says what to do), control socket, ``READY=1``.
SIGTERM / SIGINT queue a ``shutdown``: the current slot finishes, the session
log is flushed and closed, the device gets STOP (outputs low), ``STOPPING=1``
is sent and the process exits 0.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time

from controller.clock import MonotonicClock, VsyncClock
from controller.config import RigConfig
from controller.control import ControlServer
from controller.loop import RigLoop
from controller.parts import apply_calibration, open_device, open_model, open_target
from controller.realtime import enter_realtime, leave_realtime
from controller.sdnotify import SdNotifier
from controller.session_factory import SessionFactory
from controller.startup_report import report_startup
from vpigeon.errors import VPigeonError

logger = logging.getLogger(__name__)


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

    def _open(self) -> None:
        cfg = self.cfg
        spin_ns = cfg.loop.spin_us * 1000
        period_ns = int(1e9 / cfg.display.refresh_hz)
        clock = (VsyncClock(lead_ns=3 * period_ns // 4, spin_ns=spin_ns) if cfg.display.target == "window"
                 else MonotonicClock(spin_ns))
        model = open_model(cfg)
        target = open_target(cfg, clock)
        self.parts.append(target)
        calibration = apply_calibration(cfg, target)
        device = open_device(cfg)
        self.parts.append(device)
        self.device = device
        factory = SessionFactory(cfg, model, device, calibration)
        self.factory = factory
        self.loop = RigLoop(clock, target, device, factory, factory.resolve_mode, self.notifier)
        try:
            self.control = ControlServer(cfg.control.socket, self.loop).start()
        except OSError as exc:
            raise VPigeonError(f"cannot open the control socket {cfg.control.socket} ({exc})",
                               hint="set control.socket in the rig config to a writable path "
                                    "shorter than 108 bytes") from None
        factory.extra_meta["rig"] = report_startup(cfg, model, target, device, calibration)

    def run(self) -> int:
        """Run until shutdown; returns the exit code (0 on a clean stop)."""
        try:
            self._open()
        except BaseException:
            self._close()
            raise
        rt = enter_realtime(self.cfg.realtime.fifo_priority, self.cfg.realtime.cpu,
                            self.cfg.realtime.mlockall, self.cfg.realtime.gc_freeze)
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
        while not self._status_stop.wait(1.0):
            st = self.loop.status()
            now = time.monotonic()
            frame = st.get("frame", 0)
            fps = max(0, frame - last_frame) / (now - last_t)
            last_frame, last_t = frame, now
            self.notifier.status(f"{st['state']} mode={st.get('mode', '-')} fps={fps:.1f} "
                                 f"frames={frame} drops={st.get('dropped', 0)}")

    def _close(self) -> None:
        self._status_stop.set()
        if self.loop is not None and self.loop.run_ is not None:  # a fault mid-session
            self.loop._close_session("fault")
        if self.control is not None:
            self.control.close()
        for part in reversed(self.parts):  # device first: STOP, outputs low
            try:
                part.close()
            except Exception as exc:  # closing must go on: each part ends in its safe state
                logger.error("closing %s failed: %s", type(part).__name__, exc)
        self.parts.clear()
        self.notifier.close()
