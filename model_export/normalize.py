"""z-scoring of representation frames with a safe standard deviation.

``frames_norm = (frames - mean) / std`` where ``std`` is replaced by 1 for
dims whose standard deviation is below ``MIN_STD`` (constant dims), so a
constant dim maps to 0 instead of dividing by zero (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import numpy as np

from vpigeon.errors import DataFormatError

#: standard deviations below this are treated as constant dims (std := 1)
MIN_STD = 1e-8


def fit(frames: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-dim mean and safe std of ``frames``, over observed values only.

    Parameters
    ----------
    frames : ndarray of shape (T, V)
    mask : ndarray of shape (T, V), bool, optional
        True where observed; missing values are left out of the statistics.

    Returns
    -------
    mean : ndarray of shape (V,), float64
    std : ndarray of shape (V,), float64
        At least ``MIN_STD`` everywhere (1.0 where the dim is constant or
        has fewer than two observed values).
    """
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 2 or frames.shape[0] == 0:
        raise DataFormatError(f"normalize.fit: frames must have shape (T, V) with T > 0, got {frames.shape}")
    observed = np.ones(frames.shape, bool) if mask is None else np.asarray(mask, bool)
    count = observed.sum(axis=0)
    safe_count = np.maximum(count, 1)
    mean = np.where(observed, frames, 0.0).sum(axis=0) / safe_count
    var = np.where(observed, (frames - mean) ** 2, 0.0).sum(axis=0) / safe_count
    std = np.sqrt(var)
    std = np.where((std < MIN_STD) | (count < 2), 1.0, std)
    return mean, std


def apply(frames: np.ndarray, mean: np.ndarray, std: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """z-score: ``(frames - mean) / std``.

    Parameters
    ----------
    frames : ndarray of shape (..., V)
    mean, std : ndarray of shape (V,)
    out : ndarray of shape (..., V), optional
        Written in place (allocation-free use).

    Returns
    -------
    ndarray of shape (..., V)
    """
    out = np.subtract(frames, mean, out=out)
    return np.divide(out, std, out=out)


def invert(frames_norm: np.ndarray, mean: np.ndarray, std: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Undo :func:`apply`: ``frames_norm * std + mean``.

    Parameters
    ----------
    frames_norm : ndarray of shape (..., V)
    mean, std : ndarray of shape (V,)
    out : ndarray of shape (..., V), optional

    Returns
    -------
    ndarray of shape (..., V)
    """
    out = np.multiply(frames_norm, std, out=out)
    return np.add(out, mean, out=out)
