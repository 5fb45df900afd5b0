"""Host ↔ device clock report, on top of the bridge's clock sync.

``firmware_bridge.clocksync.ClockSync`` fits host time as a line in device
time from the PING/PONG exchanges with the smallest round trips. This module
only *reports* it: the offset (device − host) now, the drift, and their
uncertainties, plus the link's round-trip figures, so a lab can see whether
the sync device's timestamps can be trusted to a fraction of a frame.

Offset uncertainty is the bridge's (half the minimum RTT plus the fit's RMS
residual). Drift uncertainty treats that same figure as the error of every
point of a least-squares line through ``n`` exchanges spread evenly over the
span: ``σ_slope ≈ σ · √(12 / n) / span``. Using the whole uncertainty, not
just the residual, is deliberate: the path asymmetry that half the RTT
bounds is not random from one exchange to the next (on the sim link with
thread-scheduling noise the residual alone under-stated the drift error
5-fold). It shrinks with longer measurements.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from vpigeon.errors import CalibrationError

__all__ = ["ClockReport", "clock_report", "measure_clock"]


@dataclass(frozen=True)
class ClockReport:
    """Host ↔ device clock relation at one moment.

    Attributes
    ----------
    offset_us : float
        Device clock minus host monotonic clock at ``host_ns`` (µs).
    offset_uncertainty_us : float
    drift_ppm : float
        Device clock rate error (positive: the device clock runs fast).
    drift_uncertainty_ppm : float
    min_rtt_us : float
        Smallest PING round trip (device turnaround removed), µs.
    samples : int
        PING/PONG exchanges in the fit window.
    span_s : float
        Time the samples cover (s).
    host_ns : int
        When the report was taken (host monotonic ns).
    url : str
    drift_fitted : bool
        False when the samples spanned too short a time for the bridge to fit
        the drift (it then assumes 0 ppm; measure longer).
    """

    offset_us: float
    offset_uncertainty_us: float
    drift_ppm: float
    drift_uncertainty_ppm: float
    min_rtt_us: float
    samples: int
    span_s: float
    host_ns: int
    url: str = ""
    drift_fitted: bool = True

    def to_dict(self) -> dict:
        """JSON-ready; a non-finite figure (drift uncertainty when not fitted) becomes None."""
        return {k: (v if isinstance(v, (bool, int, str)) else (float(v) if math.isfinite(v) else None))
                for k, v in asdict(self).items()}

    def lines(self) -> list[str]:
        """Human-readable report."""
        return [
            f"device {self.url}",
            f"offset (device - host): {self.offset_us:.1f} µs ± {self.offset_uncertainty_us:.1f} µs",
            (f"drift: {self.drift_ppm:+.2f} ppm ± {self.drift_uncertainty_ppm:.2f} ppm" if self.drift_fitted
             else "drift: not fitted (samples span too short a time; measure longer)"),
            f"min round trip: {self.min_rtt_us:.1f} µs; {self.samples} samples over {self.span_s:.2f} s",
        ]


def clock_report(sync, host_ns: int, span_s: float, url: str = "") -> ClockReport:
    """Summarise a ``ClockSync`` (or anything with its attributes) at ``host_ns``.

    Parameters
    ----------
    sync : firmware_bridge.clocksync.ClockSync
    host_ns : int, the host time to report the offset at.
    span_s : float, time over which the samples were taken.
    """
    if not sync.ready:
        raise CalibrationError(f"clock: no PING/PONG exchange with {url or 'the device'} completed yet",
                               hint="check the device is connected (`vpigeon device info`) and measure longer")
    n = int(sync.n_samples)
    sigma_ns = float(sync.uncertainty_ns)
    n_used = max(2, int(n * float(getattr(sync, "best_fraction", 1.0))))
    fitted = bool(sync.rate_fitted)  # else the rate is a prior (1, or the last connection's)
    if fitted and span_s > 0:
        drift_sigma = 1e6 * sigma_ns * math.sqrt(12.0 / n_used) / (span_s * 1e9)
    else:
        drift_sigma = float("inf")
    return ClockReport(
        offset_us=float(sync.offset_ns(host_ns)) / 1000.0, offset_uncertainty_us=sigma_ns / 1000.0,
        drift_ppm=float(sync.drift_ppm), drift_uncertainty_ppm=drift_sigma,
        min_rtt_us=float(sync.min_rtt_ns) / 1000.0, samples=n, span_s=float(span_s), host_ns=int(host_ns),
        url=url, drift_fitted=bool(fitted),
    )


def measure_clock(client, clock, duration_s: float = 3.0, ping_interval_s: float = 0.05,
                  url: str = "") -> ClockReport:
    """Let an open ``SyncClient`` ping for ``duration_s`` (on ``clock``), then report.

    Parameters
    ----------
    client : firmware_bridge.host.SyncClient, opened with ``ping_interval_s``.
    clock : Clock
    duration_s : float, how long to collect exchanges.
    ping_interval_s : float, the client's PING period; the fit window
        (``client.clock_sync.n_samples`` exchanges) then spans at most
        ``n_samples * ping_interval_s``.
    """
    if duration_s <= 0:
        raise CalibrationError(f"clock: duration must be > 0 s, got {duration_s}")
    start = clock.now_ns()
    clock.sleep_until_ns(start + int(duration_s * 1e9))
    now = clock.now_ns()
    span_s = min((now - start) / 1e9, client.clock_sync.n_samples * ping_interval_s)
    return clock_report(client.clock_sync, now, span_s, url)
