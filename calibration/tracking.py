"""Mocap frame -> world (screen/arena) frame: a rigid transform fitted to marker positions (Kabsch).

The lab places a marker at a few points whose world coordinates are known
(the screen's corners and centre from the ``geometry`` section, or points
measured on the arena floor) and records where the mocap system sees it.
:func:`fit_rigid` finds the rotation ``R`` and translation ``t`` that map the
mocap positions onto the world positions in the least-squares sense (Kabsch
1976: SVD of the cross-covariance, with the reflection fixed), and reports
the residual of every point. The result is the calibration file's
``tracking`` section; the rig's tracker maps every sample through it
(:class:`controller.tracking.poses.RigidTransform`).

Points CSV (``vpigeon calibrate tracking --points FILE``): one row per point,
header ``mocap_x,mocap_y,mocap_z`` (in ``--mocap-units``) and either
``world_x_mm,world_y_mm,world_z_mm`` or ``screen_point`` (one of
:data:`SCREEN_POINTS`, resolved through the geometry section).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpigeon.errors import CalibrationError

SECTION = "tracking"
#: named points on the screen (resolved through the geometry section)
SCREEN_POINTS = ("center", "top-left", "top-right", "bottom-left", "bottom-right")
_UNITS = {"mm": 1.0, "m": 1000.0}


@dataclass(frozen=True)
class RigidFit:
    """A fitted mocap -> world transform.

    Attributes
    ----------
    rotation : ndarray (3, 3)
        Proper rotation (det = +1).
    translation_mm : ndarray (3,)
    residuals_mm : ndarray (N,)
        ``|R m_i + t - w_i|`` per point.
    """

    rotation: np.ndarray
    translation_mm: np.ndarray
    residuals_mm: np.ndarray

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_mm ** 2)))

    def to_dict(self, points: int, mocap_units: str) -> dict:
        return {"rotation": self.rotation.tolist(), "translation_mm": self.translation_mm.tolist(),
                "residuals_mm": self.residuals_mm.tolist(), "rms_mm": self.rms_mm,
                "max_residual_mm": float(self.residuals_mm.max()), "points": int(points),
                "mocap_units": mocap_units}


def fit_rigid(mocap_mm: np.ndarray, world_mm: np.ndarray) -> RigidFit:
    """Least-squares rigid transform with ``world ≈ R mocap + t``.

    Parameters
    ----------
    mocap_mm : ndarray (N, 3)
        Marker positions in the mocap frame (mm), N >= 3, not all on one line.
    world_mm : ndarray (N, 3)
        The same points in the world frame (mm).
    """
    m = np.asarray(mocap_mm, dtype=np.float64)
    w = np.asarray(world_mm, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != 3 or m.shape != w.shape or len(m) < 3:
        raise CalibrationError(f"tracking: need N >= 3 point pairs of 3 coordinates, got {m.shape} and {w.shape}",
                               hint="record the marker at three or more known points")
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(w))):
        raise CalibrationError("tracking: a point coordinate is not a finite number")
    mc, wc = m.mean(axis=0), w.mean(axis=0)
    H = (m - mc).T @ (w - wc)
    U, S, Vt = np.linalg.svd(H)
    spread = np.linalg.svd(m - mc, compute_uv=False)
    if spread[1] < 1e-6 * max(spread[0], 1e-12) or spread[1] < 1.0:
        raise CalibrationError("tracking: the points lie on one line (or one spot); the rotation about "
                               "it is undetermined", hint="use three or more points that span a triangle "
                               "at least a few cm across (e.g. three screen corners)")
    d = 1.0 if np.linalg.det(Vt.T @ U.T) >= 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    t = wc - R @ mc
    residuals = np.linalg.norm(m @ R.T + t - w, axis=1)
    return RigidFit(R, t, residuals)


def read_points(path: str | Path, mocap_units: str = "mm", screen=None) -> tuple[np.ndarray, np.ndarray]:
    """(mocap_mm (N, 3), world_mm (N, 3)) from a points CSV (see the module docstring).

    ``screen`` maps a ``screen_point`` name to its world position (mm); needed
    only when the file names screen points.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise CalibrationError(f"tracking points {path}: cannot read it ({exc})") from None
    if not rows:
        raise CalibrationError(f"tracking points {path}: no rows")
    scale = _UNITS.get(mocap_units)
    if scale is None:
        raise CalibrationError(f"tracking: --mocap-units {mocap_units!r} is not mm or m")
    mocap, world = [], []
    for n, row in enumerate(rows, start=2):
        try:
            mocap.append([float(row[f"mocap_{a}"]) * scale for a in "xyz"])
            if row.get("screen_point"):
                world.append(_screen_point(row["screen_point"].strip(), screen, path, n))
            else:
                world.append([float(row[f"world_{a}_mm"]) for a in "xyz"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"tracking points {path}, line {n}: bad or missing value ({exc})",
                                   hint="columns: mocap_x,mocap_y,mocap_z and world_x_mm,world_y_mm,"
                                        "world_z_mm (or screen_point)") from None
    return np.array(mocap), np.array(world)


def _screen_point(name: str, screen, path, line: int) -> list[float]:
    if name not in SCREEN_POINTS:
        raise CalibrationError(f"tracking points {path}, line {line}: unknown screen_point {name!r} "
                               f"(known: {', '.join(SCREEN_POINTS)})")
    if screen is None:
        raise CalibrationError(f"tracking points {path}: screen points need the geometry section",
                               hint="run `vpigeon calibrate display` first, or give world_x_mm,... columns")
    return [float(v) for v in screen[name]]


def screen_points_mm(geometry) -> dict[str, np.ndarray]:
    """World positions (mm) of :data:`SCREEN_POINTS` of a :class:`calibration.geometry.DisplayGeometry`."""
    from calibration.geometry import screen_plane_to_world_mm
    w, h = (v / 2 for v in geometry.screen_size_mm)
    xy = {"center": (0.0, 0.0), "top-left": (-w, h), "top-right": (w, h), "bottom-left": (-w, -h),
          "bottom-right": (w, -h)}  # in the screen plane: right, up (mm) from the centre
    return {name: np.asarray(screen_plane_to_world_mm(geometry, np.array(p)), dtype=np.float64)
            for name, p in xy.items()}


def load_tracking(path: str | Path) -> tuple[np.ndarray, np.ndarray] | None:
    """``(rotation (3, 3), translation_mm (3,))`` of a calibration file's tracking section, or None."""
    from calibration.calfile import read_calibration
    doc = read_calibration(path)
    section = doc.get(SECTION)
    if section is None:
        return None
    try:
        R = np.array(section["rotation"], dtype=np.float64).reshape(3, 3)
        t = np.array(section["translation_mm"], dtype=np.float64).reshape(3)
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{path}: tracking section is malformed ({exc})",
                               hint="re-run `vpigeon calibrate tracking`") from None
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) \
            or np.linalg.det(R) < 0:
        raise CalibrationError(f"{path}: tracking.rotation is not a rotation",
                               hint="re-run `vpigeon calibrate tracking`")
    return R, t
