"""Device-clock unwrapping and host/device clock sync (PROTOCOL.md section 6).

:class:`Unwrapper32` extends the device's 32-bit µs timestamps to 64 bits.
:class:`ClockSync` is a Cristian/NTP-style estimator over PING/PONG round
trips: it keeps a window of samples, uses only those with the smallest
round-trip times (the least queueing), and fits host time as a straight line
in device time by least squares (``numpy.polyfit``), which gives the offset
and the drift. Exchanges closer together than ``min_gap_us`` (the connect
burst) count once, by their quickest, so that a cluster cannot pin the slope
on one far sample.

Uncertainty: each sample's offset can be wrong by half its own round trip
(the unknown asymmetry), and a least-squares line is a weighted sum of its
samples, so at device time ``x0`` the mapping is wrong by at most
``sum_i |w_i(x0)| * rtt_i / 2`` with ``w_i(x0) = 1/n + (x0 - x̄)(x_i - x̄)/Sxx``:
no more than ``A + B * |x0 - x̄|`` (:meth:`ClockSync.uncertainty_at_ns`). The
bound grows away from the samples' centre, which is where the deadline and
the ACKs are mapped (after the newest). Until the fitted line bounds the
mapping a second past the newest exchange tighter than that, the rate is a
prior and the offset comes from the quickest exchange: the rate of the
previous connection's fit, with its own bound plus ``RATE_WANDER_PPM`` per
unit of distance; with no previous rate (first connection, or
:meth:`ClockSync.forget_rate` for another device) 1, with a ceramic
resonator's ``DRIFT_TOLERANCE_PPM``.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import NamedTuple

import numpy as np

_WRAP = 1 << 32
_HALF = 1 << 31
#: a device clock's rate error the bound allows while the rate is not yet fitted (ceramic resonators: ±0.5 %)
DRIFT_TOLERANCE_PPM = 5000.0
#: how far a device's rate may wander between connections (temperature), on top of the last fit's own bound
RATE_WANDER_PPM = 20.0
#: the rate is fitted once that bounds the mapping this far past the newest exchange tighter than the prior, µs
COMPARE_AHEAD_US = 1_000_000
#: the device stamps whole µs: each offset is also off by up to this, ns
STAMP_RESOLUTION_NS = 1000


class Unwrapper32:
    """Unwrap u32 µs timestamps to a monotone-ish 64-bit count.

    Uses the signed difference to the newest timestamp, so one a little older
    than the newest (within 2^31 µs ≈ 36 min) maps before it, not 71 min later.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget history (the device rebooted); the next timestamp maps to itself."""
        self._last32 = -1
        self._last64 = 0

    def unwrap(self, t32: int) -> int:
        if self._last32 < 0:
            self._last32, self._last64 = t32, t32
            return t32
        delta = ((t32 - self._last32 + _HALF) % _WRAP) - _HALF
        t64 = self._last64 + delta
        if delta > 0:
            self._last32, self._last64 = t32, t64
        return t64


class PingSample(NamedTuple):
    """One PING/PONG exchange: host send/receive ns, device receive/transmit µs (unwrapped)."""

    h0_ns: int
    t1_us: int
    t2_us: int
    h3_ns: int

    @property
    def rtt_ns(self) -> int:
        """Round trip minus the device's own turnaround, ns."""
        return (self.h3_ns - self.h0_ns) - (self.t2_us - self.t1_us) * 1000

    @property
    def offset_ns(self) -> float:
        """Device time minus host time at the exchange's midpoint, ns (NTP offset)."""
        return ((self.t1_us * 1000 - self.h0_ns) + (self.t2_us * 1000 - self.h3_ns)) / 2


class _Fit(NamedTuple):
    dev_ref_us: int
    host_ref_ns: int
    ns_per_us: float
    intercept_ns: float
    centre_us: float  # x̄, relative to dev_ref_us
    bound_at_centre_ns: float  # A
    bound_ns_per_us: float  # B (DRIFT_TOLERANCE_PPM's share when the rate is fixed)
    newest_us: int  # the newest sample used, relative to dev_ref_us
    rate_fitted: bool
    min_rtt_ns: int
    n_used: int


class ClockSync:
    """Maps device µs to host monotonic ns from PING/PONG samples.

    Parameters
    ----------
    window : int
        Samples kept (newest).
    best_fraction : float
        Fraction of the window, by smallest RTT, that the fit uses.
    min_span_us : int
        Below this device-time span the rate is not fitted. Above it, the rate
        is fitted as soon as that bounds the mapping a second past the newest
        exchange tighter than the prior rate does (module docstring).
    min_gap_us : int
        Exchanges less than this (device time) after a group's first join it;
        the fit takes each group's quickest only.
    """

    def __init__(self, window: int = 64, best_fraction: float = 0.5, min_span_us: int = 0,
                 min_gap_us: int = 200_000):
        self.window, self.best_fraction, self.min_span_us = window, best_fraction, min_span_us
        self.min_gap_us = min_gap_us
        self._samples: deque[PingSample] = deque(maxlen=window)
        self._fit: _Fit | None = None
        self._lock = threading.Lock()
        #: which device clock the fit is for: +1 on every reset (a reconnect, a reboot)
        self.epoch = 0
        self._previous: tuple[int, _Fit | None] = (-1, None)  # the last epoch's final fit
        self._rate_prior: tuple[float, float] | None = None  # (ns per µs, its bound in ns per µs)

    def reset(self) -> None:
        """Drop all samples (a new connection; the device may have rebooted, its clock restarted).

        The final fit of the epoch that ends is kept, so times recorded in it can
        still be mapped (``to_host_ns(t, epoch)``); older epochs map to -1.
        """
        with self._lock:
            f = self._fit
            if f is not None and f.rate_fitted:
                self._rate_prior = (f.ns_per_us, f.bound_ns_per_us + RATE_WANDER_PPM * 1e-3)
            self._previous = (self.epoch, f)
            self.epoch += 1
            self._samples.clear()
            self._fit = None

    def forget_rate(self) -> None:
        """Another device answered: its rate is unknown until fitted (the last connection's is not used)."""
        with self._lock:
            self._rate_prior = None

    @property
    def rate_fitted(self) -> bool:
        """Whether the device clock's rate is fitted (else taken from the last connection, or 1)."""
        f = self._fit
        return f is not None and f.rate_fitted

    @property
    def ready(self) -> bool:
        return self._fit is not None

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    def add(self, sample: PingSample) -> None:
        """Add one exchange and refit. Samples with negative RTT are impossible and ignored."""
        if sample.rtt_ns < 0:
            return
        with self._lock:
            self._samples.append(sample)
            self._fit = self._refit(list(self._samples))

    def _refit(self, samples: list[PingSample]) -> _Fit:
        best = sorted(_quickest_per_group(samples, self.min_gap_us), key=lambda s: s.rtt_ns)
        best = best[: max(2, int(len(best) * self.best_fraction))]
        dev_mid = np.array([(s.t1_us + s.t2_us) / 2 for s in best])
        host_mid = np.array([(s.h0_ns + s.h3_ns) / 2 for s in best])
        half_rtt = np.array([s.rtt_ns / 2 + STAMP_RESOLUTION_NS for s in best])
        dev_ref, host_ref = int(dev_mid[0]), int(host_mid[0])
        x, y = dev_mid - dev_ref, host_mid - host_ref
        # the quickest exchange alone gives the offset at the prior rate (a slower one would only add its error)
        slope, per_us = self._rate_prior or (1000.0, DRIFT_TOLERANCE_PPM * 1e-3)  # ns per µs
        fit = _Fit(dev_ref, host_ref, slope, float(y[0]), 0.0, float(half_rtt[0]), per_us, int(x.max()), False,
                   min(s.rtt_ns for s in samples), 1)
        if len(best) >= 2 and np.ptp(x) > self.min_span_us:
            fitted = _line_fit(x, y, half_rtt)._replace(dev_ref_us=dev_ref, host_ref_ns=host_ref,
                                                        min_rtt_ns=fit.min_rtt_ns)
            ahead_us = float(x.max()) + COMPARE_AHEAD_US  # where the next deadlines fall
            if _bound(fitted, ahead_us) <= _bound(fit, ahead_us):
                return fitted
        return fit

    def to_host_ns(self, device_us: int, epoch: int | None = None) -> int:
        """Host monotonic ns at device time ``device_us`` (unwrapped); -1 before the first sample.

        With ``epoch`` (the :attr:`epoch` when ``device_us`` was received) a time
        from an earlier device clock is mapped with that clock's final fit, or -1
        when that is gone: never across a reboot with the wrong fit.
        """
        f = self._fit
        if epoch is not None and epoch != self.epoch:
            prev_epoch, f = self._previous
            if prev_epoch != epoch:
                return -1
        if f is None:
            return -1
        return f.host_ref_ns + int(f.intercept_ns + f.ns_per_us * (device_us - f.dev_ref_us))

    def to_device_us(self, host_ns: int) -> int:
        """Device time (unwrapped µs) at host monotonic ``host_ns``; -1 before the first sample."""
        f = self._fit
        if f is None:
            return -1
        return f.dev_ref_us + int((host_ns - f.host_ref_ns - f.intercept_ns) / f.ns_per_us)

    def uncertainty_at_ns(self, device_us: int) -> float:
        """The most the mapping can be wrong at device time ``device_us`` (unwrapped), ns; inf before any sample.

        ``A + B * |x0 - x̄|`` (module docstring): grows with the distance from the samples' centre.
        """
        f = self._fit
        if f is None:
            return float("inf")
        return _bound(f, device_us - f.dev_ref_us)

    @property
    def uncertainty_ns(self) -> float:
        """:meth:`uncertainty_at_ns` at the newest sample the fit uses, ns (inf before any sample)."""
        f = self._fit
        return _bound(f, f.newest_us) if f is not None else float("inf")

    @property
    def drift_ppm(self) -> float:
        """Device clock rate error: positive when the device clock runs fast."""
        return (1000.0 / self._fit.ns_per_us - 1.0) * 1e6 if self._fit else 0.0

    @property
    def min_rtt_ns(self) -> int:
        return self._fit.min_rtt_ns if self._fit else -1

    def offset_ns(self, host_ns: int) -> float:
        """Device time (as ns) minus host time at ``host_ns`` from the fit (nan before any sample)."""
        f = self._fit
        if f is None:
            return float("nan")
        dev_us = f.dev_ref_us + (host_ns - f.host_ref_ns - f.intercept_ns) / f.ns_per_us
        return dev_us * 1000.0 - host_ns


def _line_fit(x, y, half_rtt) -> _Fit:
    """Least-squares line of host ``y`` (ns) on device ``x`` (µs, both relative), with its bound (module doc).

    x, y, half_rtt : ndarray, shape (n_used,)
    """
    slope, intercept = np.polyfit(x, y, 1)
    centre = float(x.mean())
    sxx = float(np.sum((x - centre) ** 2))
    per_us = float(np.sum(np.abs(x - centre) * half_rtt)) / sxx  # also the slope's own bound
    return _Fit(0, 0, float(slope), float(intercept), centre, float(half_rtt.mean()), per_us, int(x.max()), True,
                -1, len(x))


def _bound(f: _Fit, x_us: float) -> float:
    """The fit's bound at ``x_us`` (relative to its ``dev_ref_us``), ns."""
    return f.bound_at_centre_ns + f.bound_ns_per_us * abs(x_us - f.centre_us)


def _quickest_per_group(samples: list[PingSample], min_gap_us: int) -> list[PingSample]:
    """The quickest exchange of each group: exchanges less than ``min_gap_us`` after the group's first (time order)."""
    out: list[PingSample] = []
    start_us = 0
    for s in samples:
        if out and s.t1_us - start_us < min_gap_us:
            if s.rtt_ns < out[-1].rtt_ns:
                out[-1] = s
        else:
            out.append(s)
            start_us = s.t1_us
    return out
