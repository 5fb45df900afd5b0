"""Opening the rig's parts from its config: runtime model, render target, sync device, calibration.

Shared by the daemon, the benchmarks and ``vpigeon calibrate`` (which opens
the rig's own target without the daemon). Each failure raises a
:class:`vpigeon.errors.VPigeonError` that says what to do.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import time
from pathlib import Path

import numpy as np

from controller.config import RigConfig
from vpigeon.errors import CalibrationError, DeviceError

logger = logging.getLogger(__name__)


def open_model(cfg: RigConfig):
    from controller.runtime_model import RuntimeModel
    return RuntimeModel.load(cfg.model.bundle, threads=cfg.model.threads)


@dataclasses.dataclass(frozen=True)
class ModelShape:
    """What the loop process needs to know of a model that runs in the content process."""

    fps: float
    order: int


def tracking_transform(cfg: RigConfig) -> dict:
    """The mocap -> world transform of ``cfg`` (the calibration file's ``tracking`` section).

    Returns ``{"rotation", "translation_mm", "calibrated"}``. Without a tracking
    section a rig with a tracking URL is refused (:class:`vpigeon.errors.CalibrationError`)
    unless ``tracking.allow_uncalibrated`` (then the mocap frame is taken as the world frame).
    """
    found = None
    if cfg.calibration.file is not None:
        from calibration.tracking import load_tracking
        found = load_tracking(cfg.calibration.file)
    if found is not None:
        return {"rotation": found[0].tolist(), "translation_mm": found[1].tolist(), "calibrated": True}
    if not cfg.tracking.allow_uncalibrated:
        where = f"calibration file {cfg.calibration.file}" if cfg.calibration.file else "no calibration file"
        raise CalibrationError(f"tracking.url is set but {where} has no tracking section (mocap frame -> "
                               "world frame)", hint="run `vpigeon calibrate tracking --points FILE.csv`, or set "
                               "tracking.allow_uncalibrated = true if the mocap frame is the world frame")
    logger.warning("tracking: no calibration; the mocap frame is taken as the world frame "
                   "(tracking.allow_uncalibrated)")
    return {"rotation": np.eye(3).tolist(), "translation_mm": [0.0, 0.0, 0.0], "calibrated": False}


def open_tracker(cfg: RigConfig):
    """The tracker process of ``cfg.tracking`` (None without ``tracking.url``); raises TrackingError."""
    t = cfg.tracking
    if not t.url:
        return None
    from controller.tracking.proc import TrackerProcess
    transform = tracking_transform(cfg)
    settings = {"url": t.url, "units": t.units, "quaternion": t.quaternion, "max_speed_mm_s": t.max_speed_mm_s,
                "jump_floor_mm": t.jump_floor_mm, "connect_timeout_s": t.connect_timeout_s,
                "min_rate_hz": t.min_rate_hz, "max_rate_hz": t.max_rate_hz, **transform}
    priority = cfg.realtime.fifo_priority
    return TrackerProcess(settings, {"priority": priority} if priority else None)


def head_camera_factory(cfg: RigConfig, geometry: dict | None = None):
    """``() -> HeadCamera`` for ``tracking.head_perspective`` (None when off).

    The screen and the calibrated eye come from ``geometry`` (a calibration file's
    geometry section, e.g. the one a session logged) or from ``calibration.file``.
    """
    t = cfg.tracking
    if not (t.url and t.head_perspective):
        return None
    from calibration.geometry import DisplayGeometry
    from controller.tracking.head_camera import HeadCamera
    if geometry is None:
        if cfg.calibration.file is not None:
            from calibration.calfile import read_calibration
            geometry = read_calibration(cfg.calibration.file).get("geometry")
        if geometry is None:
            raise CalibrationError("tracking.head_perspective needs the calibration file's geometry section "
                                   "(the screen the camera looks through)",
                                   hint="run `vpigeon calibrate display` and set calibration.file")
    geom = DisplayGeometry.from_dict(geometry, "calibration geometry")
    offset = tuple(t.eye_offset_mm)
    return lambda: HeadCamera.from_geometry(geom, offset)


def live_track(cfg: RigConfig, tracker, clock):
    """The content engine's tracking input over ``tracker``'s buffer in this process (None without one)."""
    if tracker is None:
        return None
    from controller.tracking.live import LiveTrack
    return LiveTrack(tracker.buffer, int(cfg.tracking.lost_after_ms * 1e6), clock)


def open_content(cfg: RigConfig, clock, tracker=None):
    """The model side of the loop for ``cfg.loop``: ``(model, content)``.

    ``render_ahead = 0``: the runtime model in this process, no content source
    (the serial loop). ``render_ahead >= 1`` with ``content = "process"``: a
    :class:`controller.content_proc.ContentProcess` (started first, before any GL
    context or device thread exists) and a :class:`ModelShape`; with ``"inline"``:
    the runtime model and an :class:`controller.content_ring.InlineContent` whose
    ``engine_factory`` the caller sets (``SessionFactory.engine``).
    """
    loop = cfg.loop
    if loop.render_ahead == 0:
        return open_model(cfg), None
    if loop.content == "inline":
        from controller.content_ring import InlineContent
        return open_model(cfg), InlineContent(None, loop.content_ring, loop.content_ahead, clock)
    from controller.content_proc import ContentProcess
    priority = cfg.realtime.fifo_priority
    content = ContentProcess(cfg, loop.content_ring, loop.content_ahead,
                             {"priority": priority} if priority else None,
                             tracker_fd=tracker.fd if tracker is not None else -1)
    return ModelShape(float(content.info["fps"]), int(content.info["order"])), content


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
    d = cfg.display
    target = WindowTarget(monitor=d.monitor or 0, settings=settings, clock=clock, fullscreen=d.fullscreen,
                          size_px=size, mode_mismatch=d.mode_mismatch, refresh_hz=d.refresh_hz,
                          allow_refresh_mismatch=d.allow_refresh_mismatch)
    mode_hz = target.monitor.refresh_hz
    if mode_hz and abs(mode_hz - d.refresh_hz) > 1e-3 * d.refresh_hz:
        logger.warning("monitor %s's mode is %.3f Hz but display.refresh_hz is %g Hz; each session "
                       "start measures the refresh and refuses a mismatch unless "
                       "display.allow_refresh_mismatch", target.monitor.qualified_name, mode_hz,
                       d.refresh_hz)
    return target


def close_on_window_close(target, loop) -> None:
    """Esc or closing a window target ends the session and the daemon (a ``shutdown`` command)."""
    if hasattr(target, "on_close"):
        target.on_close = lambda reason: loop.submit("shutdown", {"reason": reason})


def open_device(cfg: RigConfig):
    """The sync client for ``sync.url``, connected if the device answers within ``connect_timeout_s``.

    Without an answer the rig starts anyway (unless ``sync.require_device``): every
    frame's pulse is logged ``no_device`` until the device appears, and the client
    connects by itself when it does (a warning says so). A malformed URL is an error.
    """
    try:
        from firmware_bridge.host import SyncClient
    except ImportError as exc:
        raise DeviceError(f"sync device {cfg.sync.url}: firmware_bridge.host is unavailable ({exc})",
                          hint="reinstall vpigeon (`pip install -e .`)") from None
    s = cfg.sync
    client = SyncClient(s.url, max_pulse_delay_ms=s.max_pulse_delay_ms)
    if s.require_device:
        return client.open(timeout_s=s.connect_timeout_s)
    client.open(wait=False)
    deadline = time.monotonic() + s.connect_timeout_s
    while not client.connected and time.monotonic() < deadline:
        time.sleep(0.01)
    if not client.connected:
        err = getattr(client.link, "last_error", None)
        logger.warning("sync device %s did not answer within %g s%s; running without it: frames are "
                       "logged 'no_device' until it appears, then it connects by itself (set "
                       "sync.require_device = true to refuse to start instead)", s.url,
                       s.connect_timeout_s, f" ({err})" if err else "")
    return client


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
    if isinstance(value, (list, tuple)):  # the calibration record's matrices and sizes stay numbers
        return [_plain(v) for v in value]
    return str(value)
