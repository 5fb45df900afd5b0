"""The tracking input's seam: a :class:`TrackingSource` chosen by URL scheme (one table).

=======================================================  =============================================
URL                                                      source
=======================================================  =============================================
``lsl://NAME?type=MoCap&timeout_s=5``                    :class:`~controller.tracking.lsl.LslSource`:
                                                         a Lab Streaming Layer stream (Vicon, OptiTrack
                                                         and Qualisys all publish to LSL)
``sim://circle?rate_hz=200&latency_ms=2&dropout=0.01``   :class:`~controller.tracking.sim.SimSource`:
                                                         a simulated live bird (path or recorded trial)
=======================================================  =============================================

A source delivers samples of 7 values: position x, y, z in the stream's units
(``mm`` or ``m``) and the orientation as a unit quaternion (``tracking.quaternion``:
``wxyz`` or ``xyzw`` order), in the mocap frame. Its device time is the capture
time mapped to the host monotonic clock; its receive time is when it reached
this host. Sources run in the tracker process (:mod:`controller.tracking.proc`),
never in the loop.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from vpigeon.errors import TrackingError

#: values per sample: x, y, z, then the quaternion
CHANNELS = 7


@dataclasses.dataclass(frozen=True)
class RawSample:
    """One sample as the source delivered it.

    Attributes
    ----------
    index : int
        The source's own counter (gaps: samples that never arrived).
    device_ns : int
        Capture time on the host monotonic clock (ns).
    receive_ns : int
        When it arrived on this host (host monotonic ns).
    values : ndarray (channels,) float64 or None
        As sent (stream units and quaternion order); None for a sample that never arrives
        (only in a simulated schedule).
    """

    index: int
    device_ns: int
    receive_ns: int
    values: np.ndarray | None


@runtime_checkable
class TrackingSource(Protocol):
    """A mocap stream of one rigid body."""

    url: str

    def open(self, timeout_s: float) -> dict:
        """Connect; returns ``{"name", "channels", "rate_hz", ...}``; raises TrackingError."""
        ...

    def read(self, timeout_s: float) -> RawSample | None:
        """The next sample (waits up to ``timeout_s``); None when none came."""
        ...

    def close(self) -> None:
        ...


def query(url: str) -> dict[str, str]:
    """The ``?key=value&...`` part of ``url`` (last value wins)."""
    return dict(parse_qsl(urlsplit(url).query, keep_blank_values=True))


def _lsl(url: str) -> TrackingSource:
    from controller.tracking.lsl import LslSource
    return LslSource(url)


def _sim(url: str) -> TrackingSource:
    from controller.tracking.sim import SimSource
    return SimSource(url)


#: URL scheme -> constructor of the source
SOURCES = {"lsl": _lsl, "sim": _sim}


def open_source(url: str) -> TrackingSource:
    """Make (not open) the source for ``url``."""
    scheme = urlsplit(url).scheme
    make = SOURCES.get(scheme)
    if make is None:
        raise TrackingError(f"tracking URL {url!r}: unknown scheme {scheme!r} (known: "
                            f"{', '.join(s + '://' for s in SOURCES)})",
                            hint="use lsl://STREAM_NAME for a lab stream or sim://circle to simulate one")
    return make(url)
