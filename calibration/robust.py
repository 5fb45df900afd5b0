"""Outlier-resistant summaries of timing samples (median, MAD, trimmed mean).

A photodiode latency run has a few wild samples (a missed edge matched to the
next flash, a frame the compositor held back). The summary keeps them visible
(``n_outliers``, ``max``) but lets none of them move the centre or the spread:
the centre is the median, the spread is the MAD scaled to a normal σ, and the
trimmed mean and the percentiles are computed on the inliers, those within
``k`` scaled MADs of the median.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

from vpigeon.errors import CalibrationError

__all__ = ["RobustStats", "robust_stats"]

#: MAD → σ of a normal distribution
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class RobustStats:
    """Summary of one sample distribution; all values in the samples' unit.

    Attributes
    ----------
    n : int, samples given.
    n_outliers : int, samples farther than ``k`` scaled MADs from the median.
    median, mad_sigma : centre and spread (MAD × 1.4826, a normal σ).
    trimmed_mean : 10 % trimmed mean of the inliers.
    inlier_std : standard deviation of the inliers.
    p05, p95, min, max : percentiles of the inliers, extremes of all samples.
    outlier_k : float, the threshold used, in scaled MADs.
    """

    n: int
    n_outliers: int
    median: float
    mad_sigma: float
    trimmed_mean: float
    inlier_std: float
    p05: float
    p95: float
    min: float
    max: float
    outlier_k: float

    def to_dict(self) -> dict:
        return {k: (int(v) if k in ("n", "n_outliers") else float(v)) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict, where: str = "stats") -> "RobustStats":
        try:
            return cls(**{k: data[k] for k in cls.__dataclass_fields__})
        except (KeyError, TypeError) as exc:
            raise CalibrationError(f"{where}: missing or bad field ({exc!r})") from None


def robust_stats(samples: np.ndarray, outlier_k: float = 5.0, where: str = "samples") -> RobustStats:
    """Summarise ``samples`` (M,) robustly; needs M ≥ 3 finite values."""
    x = np.asarray(samples, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if x.size < 3:
        raise CalibrationError(f"{where}: only {x.size} usable sample(s), need at least 3",
                               hint="run more frames (--frames) and check the photodiode sees the patch")
    median = float(np.median(x))
    mad_sigma = float(_MAD_TO_SIGMA * np.median(np.abs(x - median)))
    # a zero MAD (quantised, nearly constant samples) still flags far-off values
    scale = max(mad_sigma, 1e-9 * max(1.0, abs(median)))
    inliers = x[np.abs(x - median) <= outlier_k * scale]
    return RobustStats(
        n=int(x.size), n_outliers=int(x.size - inliers.size), median=median, mad_sigma=mad_sigma,
        trimmed_mean=float(stats.trim_mean(inliers, 0.1)), inlier_std=float(np.std(inliers)),
        p05=float(np.percentile(inliers, 5)), p95=float(np.percentile(inliers, 95)),
        min=float(x.min()), max=float(x.max()), outlier_k=float(outlier_k),
    )
