"""Display response fits from photometer readings, and the shader's inverse LUT.

A reading is (channel, drive level in [0, 1], luminance in cd/m²), taken with
the identity LUT. Per channel we fit

* a **gamma model** ``L(x) = Lmin + (Lmax - Lmin) * x ** gamma`` by robust
  least squares (``scipy.optimize.least_squares``, soft-L1 loss, so a stray
  reading does not drag the fit), and
* a **monotone LUT**: repeated readings are averaged, the means are made
  non-decreasing by isotonic regression (``scipy.optimize.isotonic_regression``,
  weighted by the number of readings) and interpolated by PCHIP, which keeps
  monotone data monotone.

Either response is inverted into the LUT the fragment shader applies: entry
``i`` of an ``L``-entry LUT is the drive level that shows the relative
luminance ``i / (L - 1)`` (0 = the display's black ``Lmin``, 1 = its white
``Lmax``). The hardware LUT is never touched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.optimize import isotonic_regression, least_squares

from vpigeon.errors import CalibrationError

__all__ = [
    "ChannelFit",
    "MIN_LEVELS",
    "fit_channel",
    "fit_gamma_model",
    "gamma_model",
    "group_readings",
    "inverse_lut",
    "monotone_response",
]

#: fewest distinct drive levels a channel needs (3 model parameters + 1 to check)
MIN_LEVELS = 4
_DENSE = 4097  # samples of the forward response used to invert it
_GAMMA_BOUNDS = (0.2, 6.0)


def gamma_model(level: np.ndarray, lmin: float, lmax: float, gamma: float) -> np.ndarray:
    """``Lmin + (Lmax - Lmin) * level ** gamma``; ``level`` (...,) in [0, 1], result cd/m²."""
    return lmin + (lmax - lmin) * np.power(np.clip(level, 0.0, 1.0), gamma)


def group_readings(levels: np.ndarray, luminance: np.ndarray, where: str = "gamma"):
    """Average repeated readings of one channel.

    Parameters
    ----------
    levels, luminance : (M,) arrays
        Drive levels in [0, 1] and readings (cd/m²).

    Returns
    -------
    x : (K,) distinct levels, increasing.
    y : (K,) mean luminance at each level (cd/m²).
    counts : (K,) int, readings per level.
    """
    levels = np.asarray(levels, dtype=float)
    luminance = np.asarray(luminance, dtype=float)
    if levels.shape != luminance.shape or levels.ndim != 1:
        raise CalibrationError(f"{where}: levels and luminances must be 1-D of equal length")
    good = np.isfinite(levels) & np.isfinite(luminance)
    x, inverse, counts = np.unique(levels[good], return_inverse=True, return_counts=True)
    y = np.bincount(inverse, weights=luminance[good], minlength=x.size) / np.maximum(counts, 1)
    return x, y, counts


def _check_enough(x: np.ndarray, y: np.ndarray, where: str) -> None:
    if x.size < MIN_LEVELS:
        raise CalibrationError(
            f"{where}: only {x.size} distinct drive level(s) measured, need at least {MIN_LEVELS}",
            hint="measure at least 9 levels from 0 to 1 (e.g. 0, 0.125, ..., 1) per channel",
        )
    if x[0] > 0.1 or x[-1] < 0.9:
        raise CalibrationError(
            f"{where}: levels span {x[0]:.3f}..{x[-1]:.3f}; the fit needs readings near 0 and near 1",
            hint="include drive levels 0 and 1 in the measurements",
        )
    if not np.max(y) - np.min(y) > 1e-6 * max(1.0, abs(np.max(y))):
        raise CalibrationError(
            f"{where}: luminance does not change with drive level (all ≈ {np.mean(y):.4g} cd/m²)",
            hint="check the photometer is on the patch and the display is on",
        )


def fit_gamma_model(x: np.ndarray, y: np.ndarray, weights: np.ndarray | None = None,
                    where: str = "gamma") -> tuple[float, float, float, float]:
    """Robust least-squares fit of :func:`gamma_model`.

    Parameters
    ----------
    x, y : (K,) levels in [0, 1] and luminances (cd/m²).
    weights : (K,) optional reading counts.

    Returns
    -------
    lmin, lmax, gamma, rms : the fitted parameters and the RMS residual (cd/m²).
    """
    span = float(np.max(y) - np.min(y))
    w = np.sqrt(np.ones_like(x) if weights is None else np.asarray(weights, dtype=float))

    def residuals(p: np.ndarray) -> np.ndarray:
        return w * (gamma_model(x, p[0], p[1], p[2]) - y) / span

    start = np.array([float(np.min(y)), float(np.max(y)), 2.2])
    lower = [-np.inf, -np.inf, _GAMMA_BOUNDS[0]]
    upper = [np.inf, np.inf, _GAMMA_BOUNDS[1]]
    result = least_squares(residuals, start, bounds=(lower, upper), loss="soft_l1", f_scale=0.02)
    lmin, lmax, gamma = (float(v) for v in result.x)
    if not result.success or not lmax > lmin:
        raise CalibrationError(f"{where}: the gamma model did not fit (lmin={lmin:.4g}, lmax={lmax:.4g})",
                               hint="check the readings increase with drive level")
    rms = float(np.sqrt(np.mean((gamma_model(x, lmin, lmax, gamma) - y) ** 2)))
    return lmin, lmax, gamma, rms


def monotone_response(x: np.ndarray, y: np.ndarray, counts: np.ndarray) -> PchipInterpolator:
    """Non-decreasing interpolant of the readings (isotonic regression + PCHIP).

    Parameters
    ----------
    x : (K,) increasing levels covering 0 and 1.
    y : (K,) mean luminances (cd/m²).
    counts : (K,) readings per level (isotonic weights).

    Returns
    -------
    PchipInterpolator on [0, 1] (cd/m²).
    """
    mono = isotonic_regression(y, weights=np.asarray(counts, dtype=float), increasing=True).x
    return PchipInterpolator(x, mono, extrapolate=True)


def inverse_lut(forward, size: int = 1024) -> tuple[np.ndarray, float, float]:
    """Invert a non-decreasing response into the shader LUT.

    Parameters
    ----------
    forward : callable (N,) levels -> (N,) cd/m²
    size : int, number of LUT entries L (≥ 2).

    Returns
    -------
    lut : (L,) float32 in [0, 1], drive level for relative luminance i / (L - 1).
    lmin, lmax : the response at levels 0 and 1 (cd/m²).
    """
    if size < 2:
        raise CalibrationError(f"gamma: LUT size must be ≥ 2, got {size}")
    x_dense = np.linspace(0.0, 1.0, _DENSE)
    y_dense = np.maximum.accumulate(np.asarray(forward(x_dense), dtype=float))
    lmin, lmax = float(y_dense[0]), float(y_dense[-1])
    rel = (y_dense - lmin) / (lmax - lmin)
    rel += 1e-12 * np.arange(rel.size)  # strictly increasing for np.interp
    lut = np.interp(np.linspace(0.0, 1.0, size), rel / rel[-1], x_dense)
    return np.clip(lut, 0.0, 1.0).astype(np.float32), lmin, lmax


@dataclass(frozen=True)
class ChannelFit:
    """Everything fitted for one channel.

    Attributes
    ----------
    channel : str
        ``gray``, ``r``, ``g`` or ``b``.
    levels, luminance_cd_m2 : (K,) float64
        Distinct drive levels and mean readings.
    counts : (K,) int64
        Readings per level.
    lmin_cd_m2, lmax_cd_m2, gamma : float
        Gamma-model parameters.
    rms_gamma_cd_m2, rms_lut_cd_m2 : float
        RMS residual of the gamma model and of the monotone LUT response.
    method : str
        ``"lut"`` or ``"gamma"``: which response ``lut`` inverts.
    lut : (L,) float32
        Inverse LUT for the shader.
    """

    channel: str
    levels: np.ndarray
    luminance_cd_m2: np.ndarray
    counts: np.ndarray
    lmin_cd_m2: float
    lmax_cd_m2: float
    gamma: float
    rms_gamma_cd_m2: float
    rms_lut_cd_m2: float
    method: str
    lut: np.ndarray

    def predict_cd_m2(self, level: np.ndarray) -> np.ndarray:
        """Luminance the fitted response predicts at drive ``level`` (...,) in [0, 1]."""
        level = np.asarray(level, dtype=float)
        if self.method == "gamma":
            return gamma_model(level, self.lmin_cd_m2, self.lmax_cd_m2, self.gamma)
        return monotone_response(self.levels, self.luminance_cd_m2, self.counts)(np.clip(level, 0, 1))

    def to_dict(self) -> dict:
        """Plain-JSON form for the calibration file."""
        return {
            "channel": self.channel, "method": self.method,
            "levels": self.levels.tolist(), "luminance_cd_m2": self.luminance_cd_m2.tolist(),
            "counts": self.counts.tolist(), "lmin_cd_m2": self.lmin_cd_m2, "lmax_cd_m2": self.lmax_cd_m2,
            "gamma": self.gamma, "rms_gamma_cd_m2": self.rms_gamma_cd_m2,
            "rms_lut_cd_m2": self.rms_lut_cd_m2, "lut": [float(v) for v in self.lut],
        }

    @classmethod
    def from_dict(cls, data: dict, where: str = "gamma") -> "ChannelFit":
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(
                channel=str(data["channel"]), method=str(data["method"]),
                levels=np.asarray(data["levels"], float), luminance_cd_m2=np.asarray(data["luminance_cd_m2"], float),
                counts=np.asarray(data["counts"], np.int64), lmin_cd_m2=float(data["lmin_cd_m2"]),
                lmax_cd_m2=float(data["lmax_cd_m2"]), gamma=float(data["gamma"]),
                rms_gamma_cd_m2=float(data["rms_gamma_cd_m2"]), rms_lut_cd_m2=float(data["rms_lut_cd_m2"]),
                lut=np.asarray(data["lut"], np.float32),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{where}: bad channel entry ({exc!r})") from None


def fit_channel(channel: str, levels: np.ndarray, luminance: np.ndarray, method: str = "lut",
                lut_size: int = 1024) -> ChannelFit:
    """Fit one channel's readings and build its shader LUT.

    Parameters
    ----------
    channel : str
    levels, luminance : (M,) readings (repeats allowed, any order).
    method : ``"lut"`` (monotone interpolation, default) or ``"gamma"``.
    lut_size : int, entries of the inverse LUT.
    """
    where = f"gamma channel {channel!r}"
    if method not in ("lut", "gamma"):
        raise CalibrationError(f"{where}: unknown method {method!r}", hint="use --model lut or --model gamma")
    x, y, counts = group_readings(levels, luminance, where)
    _check_enough(x, y, where)
    lmin, lmax, gamma, rms_gamma = fit_gamma_model(x, y, counts, where)
    x_full, y_full, c_full = _with_end_points(x, y, counts, (lmin, lmax, gamma))
    response = monotone_response(x_full, y_full, c_full)
    rms_lut = float(np.sqrt(np.mean((response(x) - y) ** 2)))
    if method == "gamma":
        lut, _, _ = inverse_lut(lambda v: gamma_model(v, lmin, lmax, gamma), lut_size)
    else:
        lut, _, _ = inverse_lut(response, lut_size)
    return ChannelFit(channel, x_full, y_full, c_full, lmin, lmax, gamma, rms_gamma, rms_lut, method, lut)


def _with_end_points(x, y, counts, params):
    """Add model values at levels 0 and 1 when they were not measured (so the LUT spans [0, 1])."""
    if x[0] > 0.0:
        x, y, counts = np.r_[0.0, x], np.r_[gamma_model(0.0, *params), y], np.r_[1, counts]
    if x[-1] < 1.0:
        x, y, counts = np.r_[x, 1.0], np.r_[y, gamma_model(1.0, *params)], np.r_[counts, 1]
    return x, y, counts
