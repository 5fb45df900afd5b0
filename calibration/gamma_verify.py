"""Verification render: step through requested luminances through the shader LUT.

Each requested luminance (cd/m²) becomes a relative luminance in [0, 1], is
drawn as one patch of a wedge by :class:`calibration.glpattern.PatternRenderer`
with the calibration's LUT in the fragment shader, and the drive level is read
back from the framebuffer. A photometer model (by default the fitted display
response; a simulated display in tests; the real photometer when a lab reads
the patches off the screen) turns that drive level into the luminance the
bird would see, and the difference to the request is the verification error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from calibration.gamma_csv import GammaCalibration
from vpigeon.errors import CalibrationError

__all__ = ["LuminanceCheck", "verify_luminance_steps", "wedge_quads"]


@dataclass(frozen=True)
class LuminanceCheck:
    """Result of a verification render.

    Attributes
    ----------
    requested_cd_m2 : (S,) float64
    drive_level : (S,) float64, read back from the framebuffer (0..1, 8-bit steps).
    measured_cd_m2 : (S,) float64, the photometer model's reading of each patch.
    image : (H, W, 3) uint8, the rendered wedge (row 0 at the top).
    """

    requested_cd_m2: np.ndarray
    drive_level: np.ndarray
    measured_cd_m2: np.ndarray
    image: np.ndarray

    @property
    def error_cd_m2(self) -> np.ndarray:
        """(S,) measured − requested."""
        return self.measured_cd_m2 - self.requested_cd_m2

    def max_relative_error(self) -> float:
        """Largest |error| as a fraction of the requested range (max − min)."""
        span = float(np.ptp(self.requested_cd_m2)) or 1.0
        return float(np.max(np.abs(self.error_cd_m2)) / span)


def wedge_quads(steps: int) -> np.ndarray:
    """``steps`` side-by-side vertical patches filling clip space, (S, 4, 3) float32."""
    edges = np.linspace(-1.0, 1.0, steps + 1)
    quads = np.zeros((steps, 4, 3), np.float32)
    quads[:, :, 0] = np.stack([edges[:-1], edges[1:], edges[1:], edges[:-1]], axis=1)
    quads[:, :, 1] = np.array([-1.0, -1.0, 1.0, 1.0])
    return quads


def verify_luminance_steps(gamma: GammaCalibration, requested_cd_m2: np.ndarray | None = None, steps: int = 11,
                           photometer: Callable[[np.ndarray], np.ndarray] | None = None,
                           size_px: tuple[int, int] = (440, 64)) -> LuminanceCheck:
    """Render a luminance wedge through ``gamma.shader_lut`` and read it back.

    Parameters
    ----------
    gamma : GammaCalibration
    requested_cd_m2 : (S,) optional; default ``steps`` values evenly from black to white.
    photometer : callable (S,) drive level -> (S,) cd/m², default the fitted response.
    size_px : (2,) framebuffer size; each patch is ``width / S`` pixels wide.
    """
    from calibration.glpattern import PatternRenderer

    lmin, lmax = gamma.lmin_lmax_cd_m2()
    req = np.linspace(lmin, lmax, steps) if requested_cd_m2 is None else np.asarray(requested_cd_m2, float)
    if req.ndim != 1 or req.size < 1 or np.any(req < lmin - 1e-9) or np.any(req > lmax + 1e-9):
        raise CalibrationError(
            f"gamma verify: requested luminances must lie in the display's range {lmin:.3g}..{lmax:.3g} cd/m²",
            hint="ask only for luminances between the measured black and white",
        )
    rel = (req - lmin) / (lmax - lmin)
    with PatternRenderer(size_px) as renderer:
        renderer.set_gamma_lut(gamma.shader_lut)
        eye4 = np.eye(4, dtype=np.float32)
        image = renderer.render(wedge_quads(req.size), rel, eye4, eye4)
    width = size_px[0]
    centres = ((np.arange(req.size) + 0.5) * width / req.size).astype(int)
    drive = image[size_px[1] // 2, centres, 1].astype(float) / 255.0
    reading = gamma.predict_gray_cd_m2 if photometer is None else photometer
    return LuminanceCheck(req, drive, np.asarray(reading(drive), dtype=float), image)
