"""The calibration file: one versioned JSON document per monitor.

Layout (``format`` and ``version`` are checked on every read)::

    {
      "format": "vpigeon-calibration", "version": 1,
      "created_utc": "2026-12-13T05:40:00Z", "updated_utc": "...",
      "monitor": {"name": "DELL U2417H", "id": "DEL:40f7:serial"},
      "resolution_px": [1920, 1080],
      "geometry": {..., "view": [[4x4]], "proj": [[4x4]], "measured_utc": "..."},
      "gamma":    {..., "shader_lut": [L floats], "measured_utc": "..."},
      "latency":  {..., "measured_utc": "..."},
      "clock":    {..., "measured_utc": "..."}
    }

Each ``vpigeon calibrate`` step writes its own section and keeps the others.
A file made for another monitor or resolution is refused
(:class:`vpigeon.errors.CalibrationError`) unless the override is given.
The rig applies a file through :func:`load_for_display`.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from calibration.gamma_csv import GammaCalibration
from calibration.geometry import DisplayGeometry, camera_matrices
from calibration.latency_result import LatencyCalibration
from vpigeon.errors import CalibrationError

__all__ = [
    "FORMAT", "SECTIONS", "VERSION", "DisplayCalibration", "check_display", "display_identity", "load_for_display",
    "new_calibration", "read_calibration", "update_section", "utc_now", "write_calibration",
]

FORMAT = "vpigeon-calibration"
VERSION = 1
SECTIONS = ("geometry", "gamma", "latency", "clock", "tracking")
_log = logging.getLogger(__name__)
_MISMATCH_HINT = ("re-run `vpigeon calibrate` on this monitor, or pass --allow-calibration-mismatch "
                  "(config: calibration.allow_mismatch = true) if you know the file still applies")


def utc_now() -> str:
    """The current UTC time, ISO 8601 with a Z, to the second."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def display_identity(target=None, configured: str = "") -> str:
    """The monitor name a calibration is made for and checked against.

    A configured name (``display.monitor``, not an index) wins; else the name
    the window target reports (``target.monitor.name``); else ``"headless"``.
    :func:`load_for_display` applies the same rule to the name it is given.
    """
    configured = str(configured or "").strip()
    if configured and not configured.isdigit():
        return configured
    reported = getattr(getattr(target, "monitor", None), "name", "")
    if reported:
        return str(reported)
    return configured if configured else "headless"


def new_calibration(monitor_name: str, resolution_px, monitor_id: str = "") -> dict:
    """An empty calibration document for one monitor at one resolution."""
    if not str(monitor_name).strip():
        raise CalibrationError("calibration: the monitor needs a name",
                               hint="pass --monitor NAME (the name the window target reports, or your own)")
    now = utc_now()
    return {"format": FORMAT, "version": VERSION, "created_utc": now, "updated_utc": now,
            "monitor": {"name": str(monitor_name), "id": str(monitor_id)},
            "resolution_px": _resolution(resolution_px, "resolution_px")}


def _resolution(value, where: str) -> list[int]:
    try:
        width, height = (int(v) for v in value)
    except (TypeError, ValueError):
        raise CalibrationError(f"calibration: {where} must be [width, height], got {value!r}") from None
    if width <= 0 or height <= 0:
        raise CalibrationError(f"calibration: {where} must be positive, got {value!r}")
    return [width, height]


def read_calibration(path: str | Path) -> dict:
    """Read and check a calibration file (format, version, monitor, resolution)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"calibration file {path} not found",
                               hint="create it with `vpigeon calibrate display --cal FILE`") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"calibration file {path} is unreadable or not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibrationError(f"{path}: not a vpigeon calibration file (format != {FORMAT!r})")
    version = doc.get("version")
    if not isinstance(version, int) or version > VERSION or version < 1:
        raise CalibrationError(f"{path}: calibration version {version!r} is not supported (this vpigeon reads 1..{VERSION})",
                               hint="upgrade vpigeon, or re-run the calibration with this version")
    if not isinstance(doc.get("monitor"), dict) or "name" not in doc["monitor"]:
        raise CalibrationError(f"{path}: key monitor.name is missing")
    doc["resolution_px"] = _resolution(doc.get("resolution_px"), f"{path}: resolution_px")
    return doc


def write_calibration(path: str | Path, doc: dict) -> Path:
    """Write ``doc`` atomically (temporary file + rename), so a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        text = json.dumps(doc, indent=1, allow_nan=False)
    except ValueError as exc:  # NaN or inf somewhere: refuse rather than write non-standard JSON
        raise CalibrationError(f"calibration {path}: a value is not a finite number ({exc})",
                               hint="re-run the calibration step; this is a bug if it persists") from None
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise CalibrationError(f"cannot write calibration file {path}: {exc}") from None
    return path


def check_display(doc: dict, monitor_name: str, resolution_px, allow_mismatch: bool = False,
                  where: str = "calibration") -> bool:
    """Refuse a calibration made for another monitor or resolution.

    Returns True when it matches, False when it does not but ``allow_mismatch``
    is set (a warning is logged); otherwise raises :class:`CalibrationError`.
    """
    want = _resolution(resolution_px, "resolution_px")
    problems = []
    if str(doc["monitor"]["name"]) != str(monitor_name):
        problems.append(f"monitor {doc['monitor']['name']!r}, not {str(monitor_name)!r}")
    if doc["resolution_px"] != want:
        problems.append(f"resolution {doc['resolution_px'][0]}x{doc['resolution_px'][1]}, not {want[0]}x{want[1]}")
    if not problems:
        return True
    message = f"{where} was made for " + " and ".join(problems)
    if not allow_mismatch:
        raise CalibrationError(message, hint=_MISMATCH_HINT)
    _log.warning("%s; using it anyway (allow_mismatch)", message)
    return False


def update_section(path: str | Path, section: str, data: dict, monitor_name: str, resolution_px,
                   monitor_id: str = "", allow_mismatch: bool = False) -> dict:
    """Set one section of the file at ``path`` (creating the file), keep the others.

    An existing file for another monitor/resolution is refused unless
    ``allow_mismatch``, in which case it is started afresh for this display.
    """
    if section not in SECTIONS:
        raise CalibrationError(f"calibration: unknown section {section!r} (known: {', '.join(SECTIONS)})")
    path = Path(path)
    doc = new_calibration(monitor_name, resolution_px, monitor_id)
    if path.exists():
        old = read_calibration(path)
        if check_display(old, monitor_name, resolution_px, allow_mismatch, where=str(path)):
            doc = old
    doc[section] = {**data, "measured_utc": utc_now()}
    doc["updated_utc"] = doc[section]["measured_utc"]
    if monitor_id:
        doc["monitor"]["id"] = str(monitor_id)
    write_calibration(path, doc)
    return doc


def geometry_section(geom: DisplayGeometry) -> dict:
    """The ``geometry`` section: the inputs plus the matrices they give."""
    view, proj = camera_matrices(geom)
    return {**geom.to_dict(), "view": view.astype(float).tolist(), "proj": proj.astype(float).tolist()}


@dataclass(frozen=True)
class DisplayCalibration:
    """What the rig loop applies (from :func:`load_for_display`).

    Attributes
    ----------
    view, proj : (4, 4) float32, for ``RenderTarget.set_camera``; None when
        the file has no geometry section (the rig keeps its default camera).
    gamma_lut : (L,) float32 in [0, 1], for ``RenderTarget.set_gamma_lut``
        (the identity ramp when the file has no gamma section).
    latency : LatencyCalibration or None
    gamma_lut_rgb : (L, 3) float32 or None, per-channel LUTs when r, g and b
        were measured (the rig's render targets accept this form too).
    gamma_calibrated : bool, whether ``gamma_lut`` came from measurements.
    matches_display : bool, False when a mismatch was allowed by the override.
    path : str, the file.
    record : dict, the whole file, for the session log.
    """

    view: np.ndarray | None
    proj: np.ndarray | None
    gamma_lut: np.ndarray
    gamma_lut_rgb: np.ndarray | None
    latency: LatencyCalibration | None
    gamma_calibrated: bool
    matches_display: bool
    path: str
    record: dict

    @property
    def display_latency_ms(self) -> float | None:
        """Median photodiode edge − present, in ms (None without a latency section)."""
        return None if self.latency is None else self.latency.display_latency_ms()


def load_for_display(path: str | Path, monitor_name: str, resolution_px, allow_mismatch: bool = False,
                     require: tuple[str, ...] = ("geometry",), target=None) -> DisplayCalibration:
    """Load a calibration for the display the rig is about to open.

    Parameters
    ----------
    path : calibration file.
    monitor_name : the configured monitor (``display.monitor``: a name, an
        index or ""); resolved by :func:`display_identity`.
    resolution_px : (2,) the framebuffer size the rig uses.
    allow_mismatch : accept a file made for another monitor/resolution.
    require : sections that must be present (default geometry only).
    target : the opened render target, optional; a window target's reported
        monitor name is used when ``monitor_name`` is not a name.
    """
    doc = read_calibration(path)
    monitor = display_identity(target, monitor_name)
    matches = check_display(doc, monitor, resolution_px, allow_mismatch, where=str(path))
    for section in require:
        if section not in doc:
            raise CalibrationError(f"{path}: has no {section!r} section",
                                   hint=f"run `vpigeon calibrate {'display' if section == 'geometry' else section}`")
    view, proj = _matrices(doc, path)
    gamma = GammaCalibration.from_dict(doc["gamma"], f"{path}: gamma") if "gamma" in doc else None
    latency = LatencyCalibration.from_dict(doc["latency"], f"{path}: latency") if "latency" in doc else None
    lut = gamma.shader_lut if gamma is not None else np.linspace(0.0, 1.0, 256, dtype=np.float32)
    return DisplayCalibration(view=view, proj=proj, gamma_lut=lut,
                              gamma_lut_rgb=None if gamma is None else gamma.shader_lut_rgb, latency=latency,
                              gamma_calibrated=gamma is not None, matches_display=matches,
                              path=str(path), record=doc)


def _matrices(doc: dict, path) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Camera of the geometry section, recomputed from its inputs (the stored matrices are for reading)."""
    if "geometry" not in doc:
        return None, None
    geom = DisplayGeometry.from_dict(doc["geometry"], f"{path}: geometry")
    return camera_matrices(geom)
