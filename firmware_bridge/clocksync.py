"""Device-clock unwrapping and host/device clock sync (PROTOCOL.md section 6).

:class:`Unwrapper32` extends the device's 32-bit µs timestamps to 64 bits.
:class:`ClockSync` is a Cristian/NTP-style estimator over PING/PONG round
trips: it keeps a window of samples, uses only those with the smallest
round-trip times (the least queueing), and fits host time as a straight line
in device time by least squares (``numpy.polyfit``), which gives the offset
and the drift. It maps device µs to host monotonic ns with an uncertainty of
half the largest RTT among the samples it fits plus the fit's RMS residual
(each sample's offset can be wrong by half its own round trip).
"""

from __future__ import annotations

import threading
from collections import deque
from typing import NamedTuple

import numpy as np

_WRAP = 1 << 32
_HALF = 1 << 31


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
    uncertainty_ns: float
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
        Below this device-time span the drift is not fitted (rate fixed to 1).
    """

    def __init__(self, window: int = 64, best_fraction: float = 0.5, min_span_us: int = 2_000_000):
        self.window, self.best_fraction, self.min_span_us = window, best_fraction, min_span_us
        self._samples: deque[PingSample] = deque(maxlen=window)
        self._fit: _Fit | None = None
        self._lock = threading.Lock()
        #: which device clock the fit is for: +1 on every reset (a reconnect, a reboot)
        self.epoch = 0
        self._previous: tuple[int, _Fit | None] = (-1, None)  # the last epoch's final fit

    def reset(self) -> None:
        """Drop all samples (a new connection; the device may have rebooted, its clock restarted).

        The final fit of the epoch that ends is kept, so times recorded in it can
        still be mapped (``to_host_ns(t, epoch)``); older epochs map to -1.
        """
        with self._lock:
            self._previous = (self.epoch, self._fit)
            self.epoch += 1
            self._samples.clear()
            self._fit = None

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
        samples.sort(key=lambda s: s.rtt_ns)
        best = samples[: max(2, int(len(samples) * self.best_fraction))]
        dev_mid = np.array([(s.t1_us + s.t2_us) / 2 for s in best])
        host_mid = np.array([(s.h0_ns + s.h3_ns) / 2 for s in best])
        dev_ref, host_ref = int(dev_mid[0]), int(host_mid[0])
        x, y = dev_mid - dev_ref, host_mid - host_ref
        if len(best) >= 3 and np.ptp(x) >= self.min_span_us:
            slope, intercept = np.polyfit(x, y, 1)
        else:
            slope, intercept = 1000.0, float(np.mean(y - 1000.0 * x))
        resid = y - (slope * x + intercept)
        rms = float(np.sqrt(np.mean(resid**2)))
        # each sample's offset is wrong by at most half its own RTT (the unknown asymmetry), so the
        # fit of the samples used is bounded by the largest of them, not the smallest
        bound_rtt = best[-1].rtt_ns
        return _Fit(dev_ref, host_ref, float(slope), float(intercept), bound_rtt / 2 + rms, samples[0].rtt_ns,
                    len(best))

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

    @property
    def uncertainty_ns(self) -> float:
        """Half the largest RTT of the samples the fit uses plus its RMS residual, ns (inf before any sample)."""
        return self._fit.uncertainty_ns if self._fit else float("inf")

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
