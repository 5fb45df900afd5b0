"""What every ``vpigeon calibrate`` step shares: the rig config, the file, the display identity."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

from calibration.calfile import display_identity
from calibration.geometry import DisplayGeometry
from vpigeon.errors import CalibrationError, ConfigError

__all__ = ["CalibrationContext", "GEOMETRY_KEYS", "add_common_options", "context_from_args", "display_identity"]

#: keys of the rig config's open ``[calibration]`` table that hold geometry inputs
GEOMETRY_KEYS = {
    "screen_size_mm": 2, "viewing_distance_mm": 1, "eye_offset_mm": 2, "screen_center_mm": 3,
    "screen_yaw_deg": 1, "near_mm": 1, "far_mm": 1,
}


def add_common_options(parser: argparse.ArgumentParser, device: bool = False) -> None:
    parser.add_argument("--config", type=Path, help="rig TOML (display, sync and [calibration] keys)")
    parser.add_argument("--cal", type=Path, help="calibration file (default: calibration.file, else calibration.json)")
    parser.add_argument("--monitor", help="monitor name to record/check (default: display.monitor, else 'headless')")
    parser.add_argument("--resolution", help="WIDTHxHEIGHT in px (default: display.width_px x display.height_px)")
    parser.add_argument("--allow-calibration-mismatch", action="store_true",
                        help="overwrite/accept a file made for another monitor or resolution")
    if device:
        parser.add_argument("--url", help="sync device URL (default: sync.url), e.g. sim://?display_latency_us=8000")


@dataclass(frozen=True)
class CalibrationContext:
    """Resolved settings of one calibration step."""

    cfg: object  # controller.config.RigConfig
    cal_file: Path
    monitor: str
    resolution_px: tuple[int, int]
    allow_mismatch: bool
    url: str

    def geometry(self, args) -> DisplayGeometry:
        """Geometry from ``[calibration]`` keys overridden by the command-line options."""
        extra = dict(getattr(self.cfg.calibration, "extra", {}) or {})
        values = {key: _config_value(extra, key, n) for key, n in GEOMETRY_KEYS.items() if key in extra}
        cli = {"screen_size_mm": args.screen_mm, "viewing_distance_mm": args.distance_mm,
               "eye_offset_mm": args.eye_offset_mm, "screen_center_mm": args.screen_center_mm,
               "screen_yaw_deg": args.screen_yaw_deg}
        values.update({k: v for k, v in cli.items() if v is not None})
        for key, flag in (("screen_size_mm", "--screen-mm"), ("viewing_distance_mm", "--distance-mm")):
            if key not in values:
                raise CalibrationError(f"display: {key} is not given",
                                       hint=f"pass {flag} or set calibration.{key} in the rig config")
        yaw = values.pop("screen_yaw_deg", 0.0)
        to_tuple = {k: (tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in values.items()}
        return DisplayGeometry(resolution_px=self.resolution_px, screen_yaw_rad=math.radians(float(yaw)), **to_tuple)


def _config_value(extra: dict, key: str, n: int):
    value = extra[key]
    items = value if isinstance(value, list) else [value]
    if len(items) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
        raise ConfigError(f"key calibration.{key} must be {'a number' if n == 1 else f'a list of {n} numbers'}, "
                          f"got {value!r}")
    return [float(v) for v in items] if n > 1 else float(items[0])


def _parse_resolution(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CalibrationError(f"--resolution {text!r} is not WIDTHxHEIGHT", hint="e.g. --resolution 1920x1080") from None
    return width, height


def _window_monitor(cfg):
    """The monitor a window target would open (has ``.name``), or None for headless/named displays."""
    configured = str(cfg.display.monitor or "").strip()
    if cfg.display.target != "window" or (configured and not configured.isdigit()):
        return None
    from controller.render.window import list_monitors, select_monitor

    return select_monitor(list_monitors(), int(configured or 0))


class _HasMonitor:
    def __init__(self, monitor):
        self.monitor = monitor


def context_from_args(args, default_cal_file: str) -> CalibrationContext:
    """Resolve config, file, monitor and resolution for a step."""
    from controller import config as rig_config

    cfg = rig_config.load(args.config) if args.config else rig_config.RigConfig()
    unknown = sorted(set(getattr(cfg.calibration, "extra", {}) or {}) - set(GEOMETRY_KEYS))
    if unknown:
        raise ConfigError(f"{cfg.source}: unknown key calibration.{unknown[0]} "
                          f"(known: file, allow_mismatch, {', '.join(GEOMETRY_KEYS)})")
    cal_file = args.cal or cfg.calibration.file or Path(default_cal_file)
    resolution = (_parse_resolution(args.resolution) if args.resolution
                  else (cfg.display.width_px, cfg.display.height_px))
    monitor = args.monitor or display_identity(_HasMonitor(_window_monitor(cfg)), cfg.display.monitor)
    allow = bool(args.allow_calibration_mismatch or cfg.calibration.allow_mismatch)
    url = getattr(args, "url", None) or cfg.sync.url
    return CalibrationContext(cfg, Path(cal_file), monitor, resolution, allow, url)
