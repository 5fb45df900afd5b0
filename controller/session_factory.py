"""Building a session: metadata, the content engine, the session log (``RigLoop.open_session``).

:class:`SessionFactory` turns a ``start`` request into a
:class:`controller.loop.SessionRun`; :meth:`SessionFactory.resolve_mode`
validates a mode request. Used by the daemon, the benchmarks and
:mod:`controller.replay` (which rebuilds the content engine from a log).
"""

from __future__ import annotations

import datetime
import hashlib
import platform
import socket
import sqlite3
from pathlib import Path

import numpy as np

from controller.arena import Arena
from controller.config import RigConfig
from controller.loop import SessionRun
from controller.modes import ContentEngine
from controller.records import MODE_LABELS, FrameRing, Mode
from controller.schedule import FrameSchedule
from controller.trial import load_trial
from vpigeon import __version__
from vpigeon.errors import ConfigError, SessionError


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
    content : content source, optional
        With ``loop.render_ahead`` >= 1: where sessions get their content
        (:class:`controller.content_proc.ContentProcess` or
        :class:`controller.content_ring.InlineContent`); ``model`` then only
        needs ``fps`` and ``order``. None runs the serial loop on an engine.
    track : LiveTrack or LoggedTrack, optional
        The tracking input of closed-loop mode for engines built here (the content
        process builds its own); None: closed-loop mode only if ``tracking_ready``.
    tracker : TrackerProcess, optional
        Its counters go into each session's metadata at the end.
    camera : callable, optional
        ``camera() -> HeadCamera`` for each engine (``tracking.head_perspective``;
        :func:`controller.parts.head_camera_factory`).
    """

    def __init__(self, cfg: RigConfig, model, device, calibration: dict | None = None,
                 with_log: bool = True, extra_meta: dict | None = None, content=None, track=None,
                 tracker=None, camera=None):
        self.cfg, self.model, self.device = cfg, model, device
        self.content = content
        self.track, self.tracker, self.camera = track, tracker, camera
        self.calibration = calibration or {}
        self.with_log = with_log
        self.extra_meta = extra_meta or {}
        self.model_fps = cfg.model.fps or float(model.fps)
        self.order = int(model.order)

    def resolve_mode(self, args: dict):
        """``(mode, seed, trial)`` from a start/mode request, validated.

        A closed-loop request's behaviour is resolved too and written back into
        ``args["behaviour"]`` (its name; the default when the request named none).
        """
        mode = args.get("mode", self.cfg.session.mode)
        if mode not in MODE_LABELS:
            raise ConfigError(f"mode {mode!r} is not one of {', '.join(MODE_LABELS)}",
                              hint="use e.g. `vpigeon ctl mode generate --seed 7`")
        seed = int(args.get("seed", self.cfg.session.seed))
        if mode == Mode.CLOSEDLOOP.label:
            args["behaviour"] = self.resolve_behaviour(args)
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

    def resolve_behaviour(self, args: dict) -> str | None:
        """The behaviour name of a closed-loop request (validated; None outside closed-loop mode)."""
        if args.get("mode", self.cfg.session.mode) != Mode.CLOSEDLOOP.label:
            return None
        if not self.cfg.tracking.url and self.track is None:
            raise ConfigError("closedloop mode needs a tracking input (tracking.url in the rig config)",
                              hint="set [tracking] url = \"lsl://STREAM\" (or sim://circle to try it)")
        cfg = self.cfg
        return cfg.behaviours[cfg.behaviour_index(args.get("behaviour"))].name

    def engine(self) -> ContentEngine:
        from controller.behaviours import make_behaviours
        arena = Arena(self.cfg.arena, self.model_fps)
        return ContentEngine(self.model, self.order, arena, self.model_fps,
                             self.cfg.display.refresh_hz, make_behaviours(self.cfg.behaviours, self.model_fps),
                             self.track, self.cfg.tracking.prefetch_frames,
                             self.camera() if self.camera is not None else None)

    def __call__(self, args: dict, now_ns: int) -> SessionRun:
        mode, seed, trial = self.resolve_mode(args)
        cfg = self.cfg
        schedule = FrameSchedule(now_ns, cfg.display.refresh_hz, cfg.loop.drop_threshold)
        ring = FrameRing(cfg.loop.ring_records)
        seconds = args.get("seconds")
        stop_at = int(round(float(seconds) * cfg.display.refresh_hz)) if seconds else None
        behaviour = self.resolve_behaviour(args)
        run = SessionRun(ring=ring, schedule=schedule, stop_at=stop_at, mode=int(Mode.parse(mode)),
                         start_args=dict(args), closedloop_render_ahead=cfg.tracking.render_ahead)
        if self.content is not None and cfg.loop.render_ahead > 0:
            self.content.start(mode, seed, trial, behaviour)
            run.content, run.render_ahead = self.content, cfg.loop.render_ahead
        else:
            run.engine = self.engine()
            run.engine.set_mode(mode, seed, trial, behaviour)
        if self.tracker is not None:
            run.end_meta["tracking_counters"] = self.tracker.counters
        if self.with_log:
            run.log = self._open_log(args, mode, seed, schedule, ring)
            run.info["path"] = str(run.log.path)
            run.log.event("session_start", 0, {"mode": mode, "seed": seed})
            run.log.event("mode", 0, {"mode": mode, "seed": seed, "trial": args.get("trial")
                                      or (str(cfg.session.trial) if mode == "playback" else None),
                                      "model_step": 0, "behaviour": behaviour})
        return run

    def _tracking_meta(self) -> dict:
        """The tracking input of the session (stream, calibration transform), when there is one."""
        tracker = self.tracker
        if tracker is None:
            return {}
        return {"tracking": {"url": tracker.url, "stream": tracker.info, "transform": tracker.transform,
                             "behaviours": [b.name for b in self.cfg.behaviours]}}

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
                "order": self.order, **self._tracking_meta(), **self.extra_meta}
        try:
            return SessionLog(path, ring, meta, self.cfg.session.flush_interval_s,
                              sync_source=self.device,
                              display_latency_ns=int(self._display_latency_ms() * 1e6),
                              period_ns=schedule.period_ns).start()
        except (OSError, sqlite3.Error) as exc:
            raise SessionError(f"cannot create the session log {path} ({exc})",
                               hint="make session.log_dir in the rig config a writable directory") from None
