"""The display's real refresh, measured at session start from about a second of swaps.

A monitor set to 120 Hz may run at 119.88, or at 60 because the desktop
chose another mode, and glfw reports an integer. So at every session start
the window target swaps for :data:`MEASURE_S` and this module turns the swap
times into a :class:`DisplayTiming`:

- **driver** times (``GLX_OML_sync_control``: UST and the vblank counter MSC
  of each flip): the period is the least-squares slope of UST over MSC;
- **host** times (after swap + ``glFinish``): each interval is counted as a
  whole number of periods (``round(interval / median)``) and the period is the
  slope of the times over those counts. When the median interval is below
  :data:`UNPACED_INTERVAL_NS` or the intervals scatter (the 10-90 % spread is
  more than :data:`PACED_SPREAD` of the median), the swap did not wait for a
  vblank: vsync is off, or the X server has no display (Xvfb returns from a
  swap at once). Then there is no rate to measure and no vblank to lock to.

:func:`check_timing` applies the rule: the measured rate may differ from
``display.refresh_hz`` by at most :data:`MISMATCH_FRACTION` (0.1 %); beyond it
(or unpaced) the session is refused unless ``display.allow_refresh_mismatch``,
which turns the refusal into a warning. The schedule then runs on
:attr:`DisplayTiming.rate` (an exact fraction: the monitor's mode line when
it agrees with the measurement, else a standard rate ``N`` or ``N·1000/1001``
within :data:`SNAP_FRACTION`, else the measurement itself) and slot 0 is
put on a vblank (:meth:`DisplayTiming.phase_lock`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from fractions import Fraction

import numpy as np

from vpigeon.errors import RenderError

logger = logging.getLogger(__name__)

MEASURE_S = 1.0
MISMATCH_FRACTION = 0.001
UNPACED_INTERVAL_NS = 1_000_000  # no display refreshes faster than 1 kHz
PACED_SPREAD = 0.25
SNAP_FRACTION = 5e-5  # 50 ppm: a standard rate only when the measurement cannot tell it apart
MIN_SWAPS = 8
NS_PER_S = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class DisplayTiming:
    """What the swaps at session start showed.

    Attributes
    ----------
    source : str
        ``"driver"`` (UST/MSC flip times) or ``"host"`` (host time after the swap).
    paced : bool
        The swap waited for a vblank (False: vsync off or no real display).
    swaps : int
    seconds : float
        How long the measurement took.
    measured_hz : float
        0.0 when not paced.
    configured_hz : float
        ``display.refresh_hz``.
    rate : Fraction or None
        The rate the schedule runs on (None: not paced, the configured rate).
    vblank_ns : int
        A vblank time (the fitted one of the last swap; -1 when not paced).
    median_interval_us, spread_us : float
        Median swap interval and its 10-90 % spread.
    """

    source: str
    paced: bool
    swaps: int
    seconds: float
    measured_hz: float
    configured_hz: float
    rate: Fraction | None
    vblank_ns: int
    median_interval_us: float
    spread_us: float

    @property
    def mismatch(self) -> float:
        """|measured - configured| / configured (inf when not paced)."""
        if not self.paced:
            return math.inf
        return abs(self.measured_hz - self.configured_hz) / self.configured_hz

    def phase_lock(self, earliest_ns: int) -> int:
        """The first vblank at or after ``earliest_ns`` (``earliest_ns`` itself when not paced)."""
        if self.rate is None or self.vblank_ns < 0:
            return int(earliest_ns)
        period = Fraction(NS_PER_S) / self.rate
        n = math.ceil(Fraction(int(earliest_ns) - self.vblank_ns) / period)
        return self.vblank_ns + math.ceil(n * period)

    def as_dict(self) -> dict:
        """JSON-ready (session metadata ``display_timing``)."""
        out = dataclasses.asdict(self)
        out["rate"] = None if self.rate is None else f"{self.rate.numerator}/{self.rate.denominator}"
        out["rate_hz"] = None if self.rate is None else float(self.rate)
        return out

    def describe(self) -> str:
        """``119.880 Hz (driver flip times, 120 swaps in 1.00 s)``-like text."""
        what = "driver flip times" if self.source == "driver" else "host time after each swap"
        head = f"{self.measured_hz:.3f} Hz" if self.paced else "not paced by a vblank"
        return (f"{head} ({what}, {self.swaps} swaps in {self.seconds:.2f} s, median interval "
                f"{self.median_interval_us / 1000:.3f} ms)")


def schedule_rate(measured_hz: float, mode_rate: Fraction | None = None) -> Fraction:
    """The exact rate to schedule on for a measured one (mode line, standard rate, or the measurement)."""
    if mode_rate is not None and abs(float(mode_rate) - measured_hz) <= SNAP_FRACTION * measured_hz:
        return Fraction(mode_rate)
    for candidate in (Fraction(round(measured_hz)), Fraction(round(measured_hz * 1.001) * 1000, 1001)):
        if candidate > 0 and abs(float(candidate) - measured_hz) <= SNAP_FRACTION * measured_hz:
            return candidate
    return Fraction(measured_hz).limit_denominator(1_000_000)


def _fit(counts: np.ndarray, times_ns: np.ndarray) -> tuple[float, float]:
    """Least-squares ``times = a + period * counts``: (period ns, fitted time of the last sample)."""
    x = counts - counts[0]
    y = (times_ns - times_ns[0]).astype(np.float64)
    period, intercept = np.polyfit(x.astype(np.float64), y, 1)
    return float(period), float(times_ns[0] + intercept + period * x[-1])


def measure_timing(times_ns: np.ndarray, msc: np.ndarray | None, configured_hz: float,
                   mode_rate: Fraction | None = None) -> DisplayTiming:
    """A :class:`DisplayTiming` from swap times ``times_ns`` (n,) and, from the driver, ``msc`` (n,)."""
    times_ns = np.asarray(times_ns, np.int64)
    if len(times_ns) < MIN_SWAPS:
        raise RenderError(f"display refresh: only {len(times_ns)} swaps to measure (need {MIN_SWAPS})",
                          hint="check the window is visible and the machine is not stalled")
    seconds = float(times_ns[-1] - times_ns[0]) / NS_PER_S
    intervals = np.diff(times_ns).astype(np.float64)
    median = float(np.median(intervals))
    p10, p90 = np.percentile(intervals, [10, 90])
    spread = float(p90 - p10)
    base = dict(swaps=len(times_ns), seconds=seconds, configured_hz=float(configured_hz),
                median_interval_us=median / 1000, spread_us=spread / 1000)
    if msc is not None:
        counts = np.asarray(msc, np.int64)
        source, paced = "driver", bool(counts[-1] > counts[0])
    else:
        source = "host"
        paced = median >= UNPACED_INTERVAL_NS and spread <= PACED_SPREAD * median
        counts = np.concatenate([[0], np.cumsum(np.maximum(1, np.rint(intervals / median)))]) \
            if paced else None
    if not paced:
        return DisplayTiming(source, False, measured_hz=0.0, rate=None, vblank_ns=-1, **base)
    period_ns, last_ns = _fit(counts, times_ns)
    measured = NS_PER_S / period_ns
    return DisplayTiming(source, True, measured_hz=measured, rate=schedule_rate(measured, mode_rate),
                         vblank_ns=int(round(last_ns)), **base)


def check_timing(timing: DisplayTiming, allow_mismatch: bool, monitor: str) -> DisplayTiming:
    """Refuse (:class:`RenderError`) or warn (``allow_mismatch``) when the refresh is not the configured one."""
    if timing.paced and timing.mismatch <= MISMATCH_FRACTION:
        logger.info("display %s: measured %s; scheduling at %.6f Hz", monitor, timing.describe(),
                    float(timing.rate))
        return timing
    configured = f"display.refresh_hz = {timing.configured_hz:g}"
    if not timing.paced:
        message = (f"display refresh on monitor {monitor}: the swaps were {timing.describe()}, with "
                   f"{configured}: vsync is off in the driver, or this X server has no real display "
                   "(Xvfb returns from a swap at once)")
        hint = ("turn vsync on (Mesa: vblank_mode=3; NVIDIA: __GL_SYNC_TO_VBLANK=1) on the rig; on a "
                "virtual X server (tests, CI) set display.allow_refresh_mismatch = true")
    else:
        message = (f"display refresh on monitor {monitor}: measured {timing.describe()} differs from "
                   f"{configured} by {100 * timing.mismatch:.3f} % (more than "
                   f"{100 * MISMATCH_FRACTION:g} %)")
        hint = (f"set the monitor's mode to {timing.configured_hz:g} Hz (`xrandr --output NAME --rate "
                f"{timing.configured_hz:g}`) or display.refresh_hz = {timing.measured_hz:.3f}; "
                "display.allow_refresh_mismatch = true runs on the measured rate")
    if not allow_mismatch:
        raise RenderError(message, hint=hint)
    rate = "the measured rate" if timing.paced else f"the configured {timing.configured_hz:g} Hz"
    logger.warning("%s; display.allow_refresh_mismatch is set: scheduling on %s", message, rate)
    return timing
