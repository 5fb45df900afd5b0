"""Tolerant image comparison for golden-image tests, and PNG input/output.

Two renders of the same scene on different Mesa versions or GPUs differ by a
few levels along anti-aliased edges; a real change (a moved head, a wrong
colour) changes many pixels by a lot. :func:`compare_images` therefore counts
the pixels whose largest channel difference exceeds ``pixel_tolerance`` and
fails when their fraction exceeds ``max_differing_fraction``, or when the mean
absolute difference exceeds ``max_mean_abs``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpigeon.errors import RenderError


@dataclass(frozen=True)
class ImageDiff:
    """Outcome of :func:`compare_images`.

    Attributes
    ----------
    passed : bool
    differing_fraction : float
        Fraction of pixels whose max channel |difference| > the pixel tolerance.
    mean_abs : float
        Mean absolute difference over all pixels and channels (levels of 255).
    max_abs : int
        Largest channel difference.
    reason : str
        Why it failed ("" when it passed).
    """

    passed: bool
    differing_fraction: float
    mean_abs: float
    max_abs: int
    reason: str = ""


def compare_images(actual: np.ndarray, expected: np.ndarray, pixel_tolerance: int = 16,
                   max_differing_fraction: float = 0.005, max_mean_abs: float = 3.0) -> ImageDiff:
    """Compare (H, W, 3) uint8 images with a per-pixel tolerance and a pixel budget."""
    if actual.shape != expected.shape:
        return ImageDiff(False, 1.0, 255.0, 255,
                         f"shape {actual.shape} differs from expected {expected.shape}")
    diff = np.abs(actual.astype(np.int16) - expected.astype(np.int16))
    per_pixel = diff.max(axis=-1)
    fraction = float(np.mean(per_pixel > pixel_tolerance))
    mean_abs = float(diff.mean())
    reasons = []
    if fraction > max_differing_fraction:
        reasons.append(f"{fraction:.2%} of pixels differ by more than {pixel_tolerance} levels "
                       f"(allowed {max_differing_fraction:.2%})")
    if mean_abs > max_mean_abs:
        reasons.append(f"mean abs difference {mean_abs:.2f} > {max_mean_abs}")
    return ImageDiff(not reasons, fraction, mean_abs, int(diff.max()), "; ".join(reasons))


def difference_image(actual: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 visualisation: differing pixels red on a dimmed copy of ``expected``."""
    out = (expected // 3).astype(np.uint8)
    mask = np.abs(actual.astype(np.int16) - expected.astype(np.int16)).max(-1) > 16
    out[mask] = (255, 0, 0)
    return out


def save_png(path: str | Path, image: np.ndarray) -> None:
    """Write (H, W, 3) uint8 ``image`` as PNG."""
    from PIL import Image

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(image), "RGB").save(path, optimize=True)


def load_png(path: str | Path) -> np.ndarray:
    """Read a PNG as (H, W, 3) uint8, or raise :class:`RenderError` naming the file."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            return np.asarray(image.convert("RGB"))
    except (OSError, ValueError) as exc:
        raise RenderError(f"cannot read golden image {path}: {exc}",
                          hint="regenerate it with VPIGEON_UPDATE_GOLDEN=1 pytest "
                               "tests/test_render_golden.py") from exc
