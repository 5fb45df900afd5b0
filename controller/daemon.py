"""The rig daemon: opens the parts, serves the control socket, runs the loop.

:func:`run_daemon` is ``vpigeon run``. Order of start-up: runtime model, render
target, sync device (each failure closes what is open and raises a
:class:`VPigeonError` that says what to do), control socket, ``READY=1``.
SIGTERM / SIGINT queue a ``shutdown``: the current slot finishes, the session
log is flushed and closed, the device gets STOP (outputs low), ``STOPPING=1``
is sent and the process exits 0.
"""

from __future__ import annotations

import datetime
import hashlib
import logging
import platform
import signal
import socket
import sqlite3
import sys
import threading
import time
from pathlib import Path

import numpy as np

from controller.arena import Arena
from controller.clock import MonotonicClock, VsyncClock
from controller.config import RigConfig
from controller.control import ControlServer
from controller.loop import RigLoop, SessionRun
from controller.modes import ContentEngine
from controller.realtime import enter_realtime, leave_realtime
from controller.records import FrameRing
from controller.schedule import FrameSchedule
from controller.sdnotify import SdNotifier
from controller.trial import load_trial
from vpigeon import __version__
from vpigeon.errors import ConfigError, DeviceError, SessionError, VPigeonError

logger = logging.getLogger(__name__)


def bundle_hashes(bundle_dir: Path) -> dict[str, str]:
    """sha256 of every file in the bundle directory (session metadata)."""
    out = {}
    for path in sorted(Path(bundle_dir).rglob("*")):
        if path.is_file():
            out[str(path.relative_to(bundle_dir))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def versions() -> dict[str, str]:
    import onnxruntime
    return {"vpigeon": __version__, "python": platform.python_version(),
            "numpy": np.__version__, "onnxruntime": onnxruntime.__version__}


class SessionFactory:
    """Builds a :class:`SessionRun` per ``start`` (``RigLoop.open_session``).

    Parameters
    ----------
    cfg : RigConfig
    model : RuntimeModel (or any FrameModel with ``fps`` and ``order``)
    device : SyncDevice (its ``drain_acks``/``drain_photodiode`` feed the log)
    calibration : dict
        JSON-ready calibration summary for the metadata.
    with_log : bool
        False runs without a session file (tests of the loop alone).
    """

    def __init__(self, cfg: RigConfig, model, device, calibration: dict | None = None,
                 with_log: bool = True, extra_meta: dict | None = None):
        self.cfg, self.model, self.device = cfg, model, device
        self.calibration = calibration or {}
        self.with_log = with_log
        self.extra_meta = extra_meta or {}
        self.model_fps = cfg.model.fps or float(model.fps)
        self.order = int(model.order)

    def resolve_mode(self, args: dict):
        """``(mode, seed, trial)`` from a start/mode request, validated."""
        mode = args.get("mode", self.cfg.session.mode)
        if mode not in ("generate", "playback", "hold", "blank"):
            raise ConfigError(f"mode {mode!r} is not one of generate, playback, hold, blank",
                              hint="use e.g. `vpigeon ctl mode generate --seed 7`")
        seed = int(args.get("seed", self.cfg.session.seed))
        trial = None
        if mode == "playback":
            path = args.get("trial") or self.cfg.session.trial
            if not path:
                raise ConfigError("playback needs a trial (session.trial or --trial FILE)",
                                  hint="pass --trial FILE.npz (convert BVH/C3D with `vpigeon convert`)")
            trial = load_trial(path)
            if abs(trial.fps - self.model_fps) > 1e-6:
                raise ConfigError(f"{path}: trial fps {trial.fps:g} differs from the model's "
                                  f"{self.model_fps:g}", hint="resample it with `vpigeon convert "
                                  f"--fps {self.model_fps:g}`")
        return mode, seed, trial

    def engine(self) -> ContentEngine:
        arena = Arena(self.cfg.arena, self.model_fps)
        return ContentEngine(self.model, self.order, arena, self.model_fps,
                             self.cfg.display.refresh_hz)

    def __call__(self, args: dict, now_ns: int) -> SessionRun:
        mode, seed, trial = self.resolve_mode(args)
        cfg = self.cfg
        schedule = FrameSchedule(now_ns, cfg.display.refresh_hz, cfg.loop.drop_threshold)
        engine = self.engine()
        engine.set_mode(mode, seed, trial)
        ring = FrameRing(cfg.loop.ring_records)
        seconds = args.get("seconds")
        stop_at = int(round(float(seconds) * cfg.display.refresh_hz)) if seconds else None
        run = SessionRun(engine=engine, ring=ring, schedule=schedule, stop_at=stop_at)
        if self.with_log:
            run.log = self._open_log(args, mode, seed, schedule, ring)
            run.info["path"] = str(run.log.path)
            run.log.event("session_start", 0, {"mode": mode, "seed": seed})
            run.log.event("mode", 0, {"mode": mode, "seed": seed, "trial": args.get("trial")
                                      or (str(cfg.session.trial) if mode == "playback" else None),
                                      "model_step": 0})
        return run

    def _display_latency_ms(self) -> float:
        """Expected present-to-photodiode delay: the config's, else the calibration's, else 0."""
        return self.cfg.sync.display_latency_ms or self.calibration.get("display_latency_ms", 0.0)

    def _open_log(self, args, mode, seed, schedule, ring):
        from controller.session_log import SessionLog
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        path = Path(args.get("path") or self.cfg.session.log_dir / f"session-{stamp}.sqlite")
        meta = {"format": "vpigeon-session", "version": 1, "config": self.cfg.as_dict(),
                "bundle": str(self.cfg.model.bundle), "bundle_hashes": bundle_hashes(self.cfg.model.bundle),
                "seed": seed, "mode": mode, "calibration": self.calibration, "versions": versions(),
                "host": {"hostname": socket.gethostname(), "platform": platform.platform()},
                "started_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                "t0_ns": schedule.t0_ns, "period_ns": schedule.period_ns,
                "display_hz": self.cfg.display.refresh_hz, "model_fps": self.model_fps,
                "order": self.order, **self.extra_meta}
        try:
            return SessionLog(path, ring, meta, self.cfg.session.flush_interval_s,
                              sync_source=self.device,
                              display_latency_ns=int(self._display_latency_ms() * 1e6),
                              period_ns=schedule.period_ns).start()
        except (OSError, sqlite3.Error) as exc:
            raise SessionError(f"cannot create the session log {path} ({exc})",
                               hint="make session.log_dir in the rig config a writable directory") from None


def open_model(cfg: RigConfig):
    from controller.runtime_model import RuntimeModel
    return RuntimeModel.load(cfg.model.bundle, threads=cfg.model.threads)


def open_target(cfg: RigConfig, clock):
    from controller.render.scene import RenderSettings
    r = cfg.render
    settings = RenderSettings(background_rgb=tuple(r.background), photodiode_corner=r.photodiode_corner,
                              photodiode_size_px=r.photodiode_size_px, samples=r.samples)
    size = (cfg.display.width_px, cfg.display.height_px)
    if cfg.display.target == "headless":
        from controller.render.headless import HeadlessTarget
        return HeadlessTarget(size, settings, clock=clock)
    from controller.render.window import WindowTarget
    monitor = cfg.display.monitor
    target = WindowTarget(monitor=int(monitor) if monitor.isdigit() else (monitor or 0),
                          settings=settings, clock=clock)
    reported = getattr(target, "refresh_hz", None)
    if reported and abs(reported - cfg.display.refresh_hz) > 0.5:
        logger.warning("monitor %s reports %.3f Hz but display.refresh_hz is %.3f Hz; the schedule "
                       "uses the config value", getattr(target.monitor, "name", monitor), reported,
                       cfg.display.refresh_hz)
    return target


def open_device(cfg: RigConfig):
    try:
        from firmware_bridge.host import SyncClient
    except ImportError as exc:
        raise DeviceError(f"sync device {cfg.sync.url}: firmware_bridge.host is unavailable ({exc})",
                          hint="reinstall vpigeon (`pip install -e .`)") from None
    return SyncClient(cfg.sync.url).open(timeout_s=cfg.sync.connect_timeout_s)


def apply_calibration(cfg: RigConfig, target) -> dict:
    """Load the calibration for this display (if configured) into the target.

    Returns the JSON-ready calibration record for the session metadata (with
    ``display_latency_ms``, the median photodiode-minus-present latency, when
    the file has a latency section; the photodiode join then uses it unless
    ``sync.display_latency_ms`` is set).
    """
    cal = cfg.calibration
    if cal.file is None:
        return {}
    from calibration.calfile import load_for_display
    monitor = getattr(getattr(target, "monitor", None), "name", None) or cfg.display.monitor
    c = load_for_display(cal.file, monitor, target.size_px, allow_mismatch=cal.allow_mismatch)
    if c.view is not None and c.proj is not None:
        target.set_camera(np.asarray(c.view, np.float32), np.asarray(c.proj, np.float32))
    target.set_gamma_lut(np.asarray(c.gamma_lut, np.float32))
    out = {"file": str(cal.file), "sha256": hashlib.sha256(Path(cal.file).read_bytes()).hexdigest(),
           "matches_display": bool(c.matches_display), "record": _plain(c.record)}
    present = getattr(c.latency, "edge_minus_present_us", None) if c.latency is not None else None
    if present is not None and getattr(present, "median", None) is not None:
        out["display_latency_ms"] = float(present.median) / 1000.0
    return out


def _plain(value):
    if value is None or isinstance(value, (int, float, str, bool)):
        return value
    if hasattr(value, "__dataclass_fields__"):
        import dataclasses
        return {k: _plain(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return str(value)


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
