"""Photometer measurement files and the multi-channel gamma calibration.

CSV format (see docs/calibration.md and docs/example-gamma.csv)::

    # comments start with '#'
    channel,level,luminance_cd_m2
    gray,0.0,0.42
    gray,0.125,1.31
    ...

* ``channel``: ``gray`` (all three guns together; also ``w``/``white``/``l``),
  ``r``/``red``, ``g``/``green`` or ``b``/``blue``.
* ``level``: drive level as a fraction in [0, 1] (8-bit value / 255), shown
  with the identity LUT.
* ``luminance_cd_m2``: the photometer reading (cd/m²). Repeated levels are
  averaged.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration.gamma import ChannelFit, fit_channel, inverse_lut
from vpigeon.errors import CalibrationError

__all__ = ["GammaCalibration", "fit_measurements", "read_measurements"]

_CHANNEL_ALIASES = {
    "gray": "gray", "grey": "gray", "w": "gray", "white": "gray", "l": "gray", "lum": "gray",
    "r": "r", "red": "r", "g": "g", "green": "g", "b": "b", "blue": "b",
}
_LUMINANCE_COLUMNS = ("luminance_cd_m2", "cd_m2", "luminance")


def read_measurements(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read a measurement CSV.

    Returns
    -------
    dict channel -> (levels (M,) float64, luminance (M,) float64 cd/m²)
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"cannot read measurements {path}: {exc.strerror or exc}",
                               hint="give the photometer CSV with --measurements FILE.csv") from None
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise CalibrationError(f"{path}: no header and no readings")
    reader = csv.reader([ln for _, ln in lines])
    header = [h.strip().lower() for h in next(reader)]
    col_ch, col_lv, col_lum = _columns(header, path, lines[0][0])
    data: dict[str, tuple[list, list]] = {}
    for (lineno, _), row in zip(lines[1:], reader):
        channel, level, lum = _parse_row(row, (col_ch, col_lv, col_lum), f"{path}:{lineno}")
        data.setdefault(channel, ([], []))
        data[channel][0].append(level)
        data[channel][1].append(lum)
    if not data:
        raise CalibrationError(f"{path}: header only, no readings",
                               hint="add one row per photometer reading (channel,level,luminance_cd_m2)")
    return {ch: (np.asarray(lv), np.asarray(lum)) for ch, (lv, lum) in data.items()}


def _columns(header: list[str], path: Path, lineno: int) -> tuple[int, int, int]:
    lum = next((header.index(c) for c in _LUMINANCE_COLUMNS if c in header), None)
    if "channel" not in header or "level" not in header or lum is None:
        raise CalibrationError(
            f"{path}:{lineno}: header {','.join(header)!r} lacks channel, level or luminance_cd_m2",
            hint="the first non-comment line must be: channel,level,luminance_cd_m2",
        )
    return header.index("channel"), header.index("level"), lum


def _parse_row(row: list[str], cols: tuple[int, int, int], where: str) -> tuple[str, float, float]:
    try:
        raw_ch, raw_lv, raw_lum = (row[c].strip() for c in cols)
    except IndexError:
        raise CalibrationError(f"{where}: expected at least {max(cols) + 1} fields, got {len(row)}") from None
    channel = _CHANNEL_ALIASES.get(raw_ch.lower())
    if channel is None:
        raise CalibrationError(f"{where}: unknown channel {raw_ch!r}", hint="use gray, r, g or b")
    try:
        level, lum = float(raw_lv), float(raw_lum)
    except ValueError:
        raise CalibrationError(f"{where}: level {raw_lv!r} / luminance {raw_lum!r} is not a number") from None
    if not (np.isfinite(level) and np.isfinite(lum)):
        raise CalibrationError(f"{where}: level and luminance must be finite numbers")
    if not 0.0 <= level <= 1.0:
        raise CalibrationError(f"{where}: level {level} is outside [0, 1]",
                               hint="give drive levels as fractions (8-bit value / 255)")
    return channel, level, lum


@dataclass(frozen=True)
class GammaCalibration:
    """Fits of every measured channel and the LUT the rig's shader applies.

    Attributes
    ----------
    channels : dict str -> ChannelFit
    shader_lut : (L,) float32
        For ``RenderTarget.set_gamma_lut``: the gray channel's inverse LUT, or,
        without a gray measurement, the inverse of the summed r + g + b response.
    source : str
        The measurement file.
    """

    channels: dict = field(default_factory=dict)
    shader_lut: np.ndarray = field(default_factory=lambda: np.linspace(0, 1, 256, dtype=np.float32))
    source: str = ""

    def lmin_lmax_cd_m2(self) -> tuple[float, float]:
        """Black and white luminance the shader LUT spans (cd/m²)."""
        if "gray" in self.channels:
            fit = self.channels["gray"]
            return float(fit.predict_cd_m2(0.0)), float(fit.predict_cd_m2(1.0))
        fits = [self.channels[c] for c in "rgb"]
        return (float(sum(f.predict_cd_m2(0.0) for f in fits)), float(sum(f.predict_cd_m2(1.0) for f in fits)))

    def predict_gray_cd_m2(self, level: np.ndarray) -> np.ndarray:
        """Predicted luminance of a gray drive ``level`` (...,) (what a photometer would read)."""
        if "gray" in self.channels:
            return self.channels["gray"].predict_cd_m2(level)
        return sum(self.channels[c].predict_cd_m2(level) for c in "rgb")

    @property
    def shader_lut_rgb(self) -> np.ndarray | None:
        """(L, 3) float32 per-channel inverse LUTs (columns r, g, b) when all three were measured, else None.

        ``RenderTarget.set_gamma_lut`` of the rig's render targets also takes
        this form; it makes each gun linear on its own.
        """
        if not all(c in self.channels for c in "rgb"):
            return None
        luts = [self.channels[c].lut for c in "rgb"]
        if len({lut.size for lut in luts}) != 1:
            return None
        return np.stack(luts, axis=1).astype(np.float32)

    def to_dict(self) -> dict:
        return {"source": self.source, "shader_lut": [float(v) for v in self.shader_lut],
                "channels": {name: fit.to_dict() for name, fit in self.channels.items()}}

    @classmethod
    def from_dict(cls, data: dict, where: str = "gamma") -> "GammaCalibration":
        try:
            channels = {name: ChannelFit.from_dict(d, f"{where}.channels.{name}") for name, d in data["channels"].items()}
            lut = np.asarray(data["shader_lut"], dtype=np.float32)
        except (KeyError, TypeError, AttributeError) as exc:
            raise CalibrationError(f"{where}: missing or bad key ({exc!r})") from None
        if lut.ndim != 1 or lut.size < 2 or not np.all((lut >= 0) & (lut <= 1)):
            raise CalibrationError(f"{where}.shader_lut must be ≥ 2 values in [0, 1]")
        return cls(channels=channels, shader_lut=lut, source=str(data.get("source", "")))


def fit_measurements(readings: dict, method: str = "lut", lut_size: int = 1024, source: str = "") -> GammaCalibration:
    """Fit every channel of :func:`read_measurements` output.

    Needs a ``gray`` channel or all of ``r``, ``g``, ``b``.
    """
    fits = {ch: fit_channel(ch, lv, lum, method, lut_size) for ch, (lv, lum) in sorted(readings.items())}
    if "gray" in fits:
        shader_lut = fits["gray"].lut
    elif all(c in fits for c in "rgb"):
        summed = lambda x: sum(fits[c].predict_cd_m2(x) for c in "rgb")  # noqa: E731
        shader_lut, _, _ = inverse_lut(summed, lut_size)
    else:
        raise CalibrationError(
            f"gamma {source or 'measurements'}: found channels {sorted(fits)}; need 'gray' or all of r, g, b",
            hint="measure the gray ramp (r = g = b), or each of the red, green and blue ramps",
        )
    return GammaCalibration(channels=fits, shader_lut=shader_lut, source=source)
