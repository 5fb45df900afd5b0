"""The ruler test pattern: a millimetre grid and a 100 mm bar on the glass.

Everything is drawn in world millimetres on the screen plane through the
rig's camera, so if the printed bar measures 100 mm on the monitor with a
ruler, the geometry (screen size, resolution) is right; the pattern is the
same wherever the eye is, because points on the glass do not move with the
eye in an off-axis projection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration.geometry import DisplayGeometry, camera_matrices, pixels_per_mm, screen_plane_to_world_mm
from vpigeon.errors import CalibrationError

__all__ = ["BAR_LENGTH_MM", "measure_bar_px", "render_test_pattern", "ruler_pattern_quads", "write_png"]

#: length of the horizontal and vertical check bars (mm)
BAR_LENGTH_MM = 100.0
_BAR_THICKNESS_MM = 6.0
_GRID_LEVEL, _MAJOR_LEVEL, _BAR_LEVEL = 0.35, 0.7, 1.0


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Rectangle on the glass, (4, 2) mm corners in order around it."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def ruler_pattern_quads(geom: DisplayGeometry, grid_mm: float = 10.0):
    """Quads of the test pattern on the screen plane.

    Grid lines every ``grid_mm`` from the centre (one pixel wide; every fifth
    two pixels and brighter), a horizontal and a vertical bar of
    ``BAR_LENGTH_MM``, centred on the screen.

    Returns
    -------
    quads_mm : (Q, 4, 3) float64 world corners.
    levels : (Q,) float64 relative luminance.
    """
    if grid_mm <= 0:
        raise CalibrationError(f"display: grid spacing must be > 0 mm, got {grid_mm}")
    half_w, half_h = 0.5 * np.asarray(geom.screen_size_mm, dtype=float)
    px_mm = 1.0 / pixels_per_mm(geom)  # (2,) mm per pixel, x and y
    rects, levels = [], []
    for axis, half, half_other in ((0, half_w, half_h), (1, half_h, half_w)):
        for k in range(-int(half // grid_mm), int(half // grid_mm) + 1):
            major = k % 5 == 0
            width = px_mm[axis] * (2.0 if major else 1.0)
            pos = k * grid_mm
            if axis == 0:
                rects.append(_rect(pos - 0.5 * width, pos + 0.5 * width, -half_other, half_other))
            else:
                rects.append(_rect(-half_other, half_other, pos - 0.5 * width, pos + 0.5 * width))
            levels.append(_MAJOR_LEVEL if major else _GRID_LEVEL)
    half_bar, half_t = 0.5 * BAR_LENGTH_MM, 0.5 * _BAR_THICKNESS_MM
    offset = 0.5 * grid_mm  # bars sit between grid lines so they stay measurable
    rects.append(_rect(-half_bar, half_bar, -offset - half_t, -offset + half_t))
    rects.append(_rect(offset - half_t, offset + half_t, -half_bar, half_bar))
    levels += [_BAR_LEVEL, _BAR_LEVEL]
    return screen_plane_to_world_mm(geom, np.stack(rects)), np.asarray(levels)


def render_test_pattern(geom: DisplayGeometry, gamma_lut: np.ndarray | None = None,
                        grid_mm: float = 10.0) -> np.ndarray:
    """Render the pattern headless; returns (H, W, 3) uint8, row 0 at the top."""
    from calibration.glpattern import PatternRenderer

    view, proj = camera_matrices(geom)
    quads, levels = ruler_pattern_quads(geom, grid_mm)
    with PatternRenderer(geom.resolution_px) as renderer:
        if gamma_lut is not None:
            renderer.set_gamma_lut(gamma_lut)
        return renderer.render(quads, levels, view, proj)


def measure_bar_px(image: np.ndarray, geom: DisplayGeometry, grid_mm: float = 10.0) -> tuple[int, int]:
    """Measure the two check bars in a rendered pattern.

    Parameters
    ----------
    image : (H, W, 3) uint8 rendered pattern (row 0 at the top).

    Returns
    -------
    (horizontal_px, vertical_px) : lengths in pixels of the brightest runs
    along the row and column through the bars' middles.
    """
    ppm_x, ppm_y = pixels_per_mm(geom)
    width, height = geom.resolution_px
    row = int(round(0.5 * height + 0.5 * grid_mm * ppm_y))  # bar centre is offset down (y up on glass)
    col = int(round(0.5 * width + 0.5 * grid_mm * ppm_x))
    gray = image[..., 1].astype(int)
    peak = gray.max()
    return _longest_run(gray[row, :] >= peak), _longest_run(gray[:, col] >= peak)


def _longest_run(mask: np.ndarray) -> int:
    """Length of the longest run of True in a 1-D bool array."""
    padded = np.concatenate([[0], mask.astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(padded))
    return int((edges[1::2] - edges[0::2]).max()) if edges.size else 0


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write (H, W, 3) uint8 to a PNG file (via matplotlib's Pillow writer)."""
    from matplotlib import image as mpl_image

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        mpl_image.imsave(path, np.ascontiguousarray(image), format="png")
    except OSError as exc:
        raise CalibrationError(f"cannot write {path}: {exc}", hint="choose a writable --png path") from None
    return path
