"""Building a session: metadata, the content engine, the session log (``RigLoop.open_session``).

:class:`SessionFactory` turns a ``start`` request into a
:class:`controller.loop.SessionRun`; :meth:`SessionFactory.resolve_mode`
validates a mode request. Used by the daemon, the benchmarks and
:mod:`controller.replay` (which rebuilds the content engine from a log).
"""

from __future__ import annotations

import datetime
import hashlib
import logging
import platform
import socket
import sqlite3
from pathlib import Path

from controller.arena import Arena
from controller.commands import check_arg, session_file
from controller.config import RigConfig
from controller.loop import SessionRun
from controller.modes import ContentEngine
from controller.provenance import bundle_digest, bundle_hashes, software
from controller.records import FrameRing, Mode
from controller.schedule import FrameSchedule
from controller.trial import load_trial
from vpigeon.errors import ConfigError, SessionError

logger = logging.getLogger(__name__)

#: session labels a ``start`` request may carry (else ``[session]`` defaults), with their longest length
LABELS = {"subject": 200, "condition": 200, "notes": 10_000}


def versions() -> dict:
    """Software versions and the git commit (session metadata key ``versions``)."""
    return software()


def session_labels(args: dict, session_cfg) -> dict[str, str]:
    """``subject``, ``condition``, ``notes`` of a start request, else the config's; validated.

    Raises
    ------
    ConfigError
        When a label is not a string, too long, or (subject/condition) has a line break.
    """
    out = {}
    for key, longest in LABELS.items():
        value = args.get(key)
        value = getattr(session_cfg, key, "") if value is None else value
        if not isinstance(value, str):
            raise ConfigError(f"session {key} must be text, got {value!r}",
                              hint=f"pass --{key} TEXT to `vpigeon ctl start`")
        if len(value) > longest or (key != "notes" and ("\n" in value or "\r" in value)):
            raise ConfigError(f"session {key} {value[:40]!r}... is too long or spans lines "
                              f"(at most {longest} characters{'' if key == 'notes' else ', one line'})",
                              hint=f"shorten --{key}")
        out[key] = value
    return out


def _read_config_text(source: str) -> str | None:
    """The rig TOML as read at start-up (None for a config not from a file)."""
    try:
        return Path(source).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None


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
        self.config_text = _read_config_text(cfg.source)  # read once, near config.load: what runs

    def resolve_mode(self, args: dict):
        """``(mode, seed, trial)`` from a start/mode request, validated.

        A closed-loop request's behaviour is resolved too and written back into
        ``args["behaviour"]`` (its name; the default when the request named none).
        Raises only :class:`VPigeonError` subclasses: ``CommandError`` for a bad
        mode or seed, ``ConfigError`` for a missing or mismatched trial, the
        trial loader's ``DataFormatError`` for an unreadable trial file.
        """
        mode = check_arg("mode", "mode", args.get("mode", self.cfg.session.mode))
        seed = check_arg("mode", "seed", args.get("seed", self.cfg.session.seed))
        if mode == Mode.CLOSEDLOOP.label:
            args["behaviour"] = self.resolve_behaviour(args)
        trial = None
        if mode == "playback":
            path = args.get("trial") or self.cfg.session.trial
            if not path:
                raise ConfigError("playback needs a trial (session.trial or --trial FILE)",
                                  hint="pass --trial FILE.npz (convert BVH/C3D with `vpigeon convert`)")
            trial = load_trial(check_arg("mode", "trial", str(path)))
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
        labels = session_labels(args, self.cfg.session)
        cfg = self.cfg
        schedule = FrameSchedule(now_ns, cfg.display.refresh_hz, cfg.loop.drop_threshold)
        ring = FrameRing(cfg.loop.ring_records)
        seconds = args.get("seconds")
        stop_at = int(round(float(seconds) * cfg.display.refresh_hz)) if seconds else None
        behaviour = self.resolve_behaviour(args)
        run = SessionRun(ring=ring, schedule=schedule, stop_at=stop_at, mode=Mode.parse(mode).label,
                         start_args=dict(args), closedloop_render_ahead=cfg.tracking.render_ahead,
                         pulse_yield_ns=cfg.loop.pulse_yield_us * 1000)
        if self.content is not None and cfg.loop.render_ahead > 0:
            self.content.start(mode, seed, trial, behaviour)
            run.content, run.render_ahead = self.content, cfg.loop.render_ahead
        else:
            run.engine = self.engine()
            run.engine.set_mode(mode, seed, trial, behaviour)
        if self.tracker is not None:
            run.end_meta["tracking_counters"] = self.tracker.counters
        if self.with_log:
            run.log = self._open_log(args, mode, seed, schedule, ring, labels)
            run.info["path"] = str(run.log.path)
            run.log.event("session_start", 0, {"mode": mode, "seed": seed, **labels})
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

    def _open_log(self, args, mode, seed, schedule, ring, labels):
        from controller.session_observer import ObservedSessionLog
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        path = session_file(self.cfg.session.log_dir, args.get("path"), f"session-{stamp}.sqlite")
        meta = {**self._base_meta(), **labels, "seed": seed, "mode": mode,
                "started_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                "t0_ns": schedule.t0_ns, "period_ns": schedule.period_ns, **self._tracking_meta(),
                **self.extra_meta}
        try:
            return ObservedSessionLog(path, ring, meta, self.cfg.session.flush_interval_s,
                                      sync_source=self.device,
                                      display_latency_ns=int(self._display_latency_ms() * 1e6),
                                      period_ns=schedule.period_ns,
                                      default_trial=str(self.cfg.session.trial or "") or None).start()
        except (OSError, sqlite3.Error) as exc:
            raise SessionError(f"cannot create the session log {path} ({exc})",
                               hint="make session.log_dir in the rig config a writable directory") from None

    def _base_meta(self) -> dict:
        """Provenance every session records (docs/rig.md, "Session log")."""
        cfg, hashes = self.cfg, bundle_hashes(self.cfg.model.bundle)
        text = self.config_text
        now = _read_config_text(cfg.source)
        rig = self.extra_meta.get("rig") or {}
        return {"format": "vpigeon-session", "version": 1, "config": cfg.as_dict(),
                "config_text": text,
                "config_sha256": hashlib.sha256(text.encode()).hexdigest() if text is not None else None,
                "config_changed_since_start": (now != text) if text is not None else None,
                "bundle": str(cfg.model.bundle), "bundle_hashes": hashes,
                "bundle_sha256": bundle_digest(hashes), "calibration": self.calibration,
                "calibration_sha256": self.calibration.get("sha256"),
                "display": rig.get("display"), "versions": versions(),
                "host": {"hostname": socket.gethostname(), "platform": platform.platform()},
                "display_hz": cfg.display.refresh_hz, "model_fps": self.model_fps, "order": self.order}
