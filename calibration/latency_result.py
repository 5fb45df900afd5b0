"""The stored result of a photodiode latency run (the ``latency`` section).

Kept apart from :mod:`calibration.latency` so that loading a calibration file
never imports the device side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from calibration.robust import RobustStats
from vpigeon.errors import CalibrationError

__all__ = ["LatencyCalibration"]


def _finite_or_none(value: float):
    """JSON has no NaN/inf: store them as null."""
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class LatencyCalibration:
    """Distribution of photodiode delays, all in µs of the device clock.

    Attributes
    ----------
    edge_minus_pulse_us : RobustStats
        Photodiode rising edge − leading edge of the same frame's sync pulse.
    edge_minus_present_us : RobustStats or None
        Photodiode rising edge − the frame's ``present()`` host time mapped to
        the device clock (None when no clock mapping was available).
    flash_duration_us : RobustStats or None
        Photodiode falling − rising edge of each flash (≈ ``flash_frames`` periods).
    flashes : int
        Flashes shown.
    matched : int
        Flashes whose rising edge was found (the rest are counted as missed).
    extra_edges : int
        Rising edges that matched no flash (light leaks, flicker).
    refresh_hz : float
        Frame rate of the run.
    flash_every : int
        Frames from one flash to the next (the unambiguous latency range is
        ``flash_every / refresh_hz`` minus half a frame).
    url : str
        The sync device used.
    clock_uncertainty_us : float
        Uncertainty of the host → device mapping behind ``edge_minus_present_us``.
    """

    edge_minus_pulse_us: RobustStats
    edge_minus_present_us: RobustStats | None
    flash_duration_us: RobustStats | None
    flashes: int
    matched: int
    extra_edges: int
    refresh_hz: float
    flash_every: int
    url: str = ""
    clock_uncertainty_us: float = float("nan")

    def display_latency_ms(self) -> float:
        """Best single figure: median edge − present (or edge − pulse without a clock map), ms."""
        stats = self.edge_minus_present_us or self.edge_minus_pulse_us
        return stats.median / 1000.0

    def to_dict(self) -> dict:
        def opt(s):
            return None if s is None else s.to_dict()

        return {
            "edge_minus_pulse_us": self.edge_minus_pulse_us.to_dict(),
            "edge_minus_present_us": opt(self.edge_minus_present_us),
            "flash_duration_us": opt(self.flash_duration_us),
            "flashes": int(self.flashes), "matched": int(self.matched), "extra_edges": int(self.extra_edges),
            "refresh_hz": float(self.refresh_hz), "flash_every": int(self.flash_every), "url": str(self.url),
            "clock_uncertainty_us": _finite_or_none(self.clock_uncertainty_us),
            "display_latency_ms": self.display_latency_ms(),
        }

    @classmethod
    def from_dict(cls, data: dict, where: str = "latency") -> "LatencyCalibration":
        def opt(key):
            value = data.get(key)
            return None if value is None else RobustStats.from_dict(value, f"{where}.{key}")

        try:
            return cls(
                edge_minus_pulse_us=RobustStats.from_dict(data["edge_minus_pulse_us"], f"{where}.edge_minus_pulse_us"),
                edge_minus_present_us=opt("edge_minus_present_us"), flash_duration_us=opt("flash_duration_us"),
                flashes=int(data["flashes"]), matched=int(data["matched"]), extra_edges=int(data["extra_edges"]),
                refresh_hz=float(data["refresh_hz"]), flash_every=int(data["flash_every"]),
                url=str(data.get("url", "")),
                clock_uncertainty_us=float("nan" if data.get("clock_uncertainty_us") is None
                                           else data["clock_uncertainty_us"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{where}: missing or bad key ({exc!r})") from None
