"""Display latency measured with the photodiode.

The run shows a blank screen whose photodiode patch flashes on for
``flash_frames`` frames every ``flash_every`` frames. Every frame is presented
on a fixed schedule, followed by a sync pulse (like the rig loop). The device
stamps the pulses' leading edges (ACK) and the photodiode edges, both on its
own clock, so

* ``edge − pulse`` needs no clock mapping at all, and
* ``edge − present`` maps each ``present()`` host time to the device clock
  with the bridge's clock sync.

Matching is by time: a rising edge belongs to the latest flash whose anchor
(present, or pulse without a clock map, minus half a frame) precedes it. So
latencies from −½ frame up to ``flash_every − ½`` frames are unambiguous;
later or spurious edges are counted, never silently matched. Summaries are
robust (:mod:`calibration.robust`).

With a ``sim://`` device the render target's ``present`` is followed by the
device's ``on_present(patch_on, host_ns)`` hook (a simulated display with a
set latency and jitter), so the whole path is tested without hardware.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from calibration.latency_result import LatencyCalibration
from calibration.robust import robust_stats
from vpigeon.errors import CalibrationError

__all__ = ["FlashPlan", "LatencyRecording", "analyse_recording", "flash_pattern", "record_flashes"]


@dataclass(frozen=True)
class FlashPlan:
    """What to show.

    Attributes
    ----------
    flashes : int, number of flashes (N).
    flash_every : int, frames from one flash onset to the next (≥ 2).
    flash_frames : int, frames each flash stays on (< flash_every).
    lead_in_frames : int, dark frames first (the first flips are often late).
    """

    flashes: int = 100
    flash_every: int = 6
    flash_frames: int = 1
    lead_in_frames: int = 12

    def __post_init__(self) -> None:
        if self.flashes < 3:
            raise CalibrationError(f"latency: need at least 3 flashes, got {self.flashes}",
                                   hint="use --frames 100 or more")
        if not 1 <= self.flash_frames < self.flash_every:
            raise CalibrationError(
                f"latency: need 1 <= flash_frames < flash_every, got {self.flash_frames}, {self.flash_every}")
        if self.lead_in_frames < 0:
            raise CalibrationError(f"latency: lead_in_frames must be >= 0, got {self.lead_in_frames}")


def flash_pattern(plan: FlashPlan) -> np.ndarray:
    """Patch state of every frame, (F,) bool; ends with a full dark period."""
    total = plan.lead_in_frames + (plan.flashes + 1) * plan.flash_every
    pattern = np.zeros(total, dtype=bool)
    for k in range(plan.flashes):
        start = plan.lead_in_frames + k * plan.flash_every
        pattern[start:start + plan.flash_frames] = True
    return pattern


@dataclass
class LatencyRecording:
    """Raw record of a run.

    Attributes
    ----------
    patch_on : (F,) bool, patch state of each frame (frame id = index).
    present_ns : (F,) int64, host ns returned by ``present()``.
    acks : dict frame_id -> device µs of that frame's pulse leading edge.
    edges : (E, 2) int64, rows (edge 1/0, device µs), in arrival order.
    """

    patch_on: np.ndarray
    present_ns: np.ndarray
    acks: dict
    edges: np.ndarray


def record_flashes(target, device, clock, plan: FlashPlan, refresh_hz: float, settle_s: float = 0.25,
                   first_frame_id: int = 0) -> LatencyRecording:
    """Show the flash pattern on ``target`` and collect the device's stamps.

    Parameters
    ----------
    target : RenderTarget (``draw_blank``, ``present``).
    device : SyncDevice + SyncEventSource (``send_pulse``, ``drain_acks``,
        ``drain_photodiode``); its optional ``on_present(patch_on, host_ns)``
        is called after each present (the simulated display).
    clock : Clock, paces frames at ``refresh_hz`` on absolute deadlines; after a
        stall the schedule shifts (frames are never presented back to back, which
        would make flashes closer than the unambiguous latency range).
    settle_s : float, time to keep showing dark frames (and collecting) after the pattern.
    """
    if not refresh_hz > 0:
        raise CalibrationError(f"latency: refresh_hz must be > 0, got {refresh_hz}")
    pattern = flash_pattern(plan)
    present_ns = np.zeros(pattern.size, dtype=np.int64)
    on_present = getattr(device, "on_present", None)
    acks: list = []
    edges: list = []
    period_ns = int(round(1e9 / refresh_hz))
    t0 = clock.now_ns() + period_ns
    for i, patch in enumerate(pattern):
        earliest_ns = int(present_ns[i - 1]) + period_ns if i else t0
        if t0 + i * period_ns < earliest_ns - period_ns // 2:  # fell behind: shift, do not bunch frames up
            t0 = earliest_ns - i * period_ns
        clock.sleep_until_ns(t0 + i * period_ns)
        target.draw_blank(bool(patch))
        present_ns[i] = target.present()
        if on_present is not None:
            on_present(bool(patch), int(present_ns[i]))
        device.send_pulse(first_frame_id + i)
        acks += device.drain_acks()
        edges += device.drain_photodiode()
    for j in range(pattern.size, pattern.size + int(settle_s * refresh_hz)):  # dark frames, no pulses
        clock.sleep_until_ns(t0 + j * period_ns)
        target.draw_blank(False)
        target.present()
        acks += device.drain_acks()
        edges += device.drain_photodiode()
    ack_map = {int(fid) - first_frame_id: int(t_us) for fid, t_us, *_ in acks}
    edge_arr = np.array([(int(e), int(t)) for e, t, *_ in edges], dtype=np.int64).reshape(-1, 2)
    return LatencyRecording(pattern, present_ns, ack_map, edge_arr)


def _onsets(patch_on: np.ndarray) -> np.ndarray:
    """Frame indices where the patch turns on, (K,) int."""
    prev = np.concatenate([[False], patch_on[:-1]])
    return np.flatnonzero(patch_on & ~prev)


def _match_rising(anchors_us: np.ndarray, rising_us: np.ndarray):
    """Assign each rising edge to the latest anchor before it.

    Returns
    -------
    first_edge : (K,) float64, the first edge after each anchor (NaN if none).
    extra : int, edges before the first anchor or after a flash already had one.
    """
    first_edge = np.full(anchors_us.size, np.nan)
    extra = 0
    for e in np.sort(rising_us):
        k = int(np.searchsorted(anchors_us, e, side="right")) - 1
        if k < 0 or not np.isnan(first_edge[k]):
            extra += 1
        else:
            first_edge[k] = e
    return first_edge, extra


def _first_falling(rising: np.ndarray, falling_us: np.ndarray, limit_us: np.ndarray) -> np.ndarray:
    """For each rising edge (K,), the first falling edge after it and before ``limit_us`` (K,)."""
    falling_us = np.sort(falling_us)
    out = np.full(rising.size, np.nan)
    for k, r in enumerate(rising):
        if np.isnan(r):
            continue
        j = int(np.searchsorted(falling_us, r, side="right"))
        if j < falling_us.size and falling_us[j] < limit_us[k]:
            out[k] = falling_us[j]
    return out


def analyse_recording(rec: LatencyRecording, refresh_hz: float, flash_every: int,
                      to_device_us: Callable[[np.ndarray], np.ndarray] | None = None,
                      clock_uncertainty_us: float = float("nan"), url: str = "",
                      outlier_k: float = 5.0) -> LatencyCalibration:
    """Turn a recording into latency distributions.

    Parameters
    ----------
    rec : LatencyRecording
    to_device_us : callable (K,) host ns -> (K,) device µs, or None (then
        only ``edge − pulse`` is reported and matching anchors on the pulses).
    """
    onsets = _onsets(rec.patch_on)
    pulse_us = np.array([rec.acks.get(int(i), np.nan) for i in onsets], dtype=float)
    present_us = None if to_device_us is None else np.asarray(to_device_us(rec.present_ns[onsets]), float)
    half_frame_us = 0.5e6 / refresh_hz
    anchors = (present_us if present_us is not None else pulse_us) - half_frame_us
    if np.any(np.isnan(anchors)) or np.any(np.diff(anchors) <= 0):
        raise CalibrationError(
            f"latency: {int(np.isnan(anchors).sum())} of {anchors.size} flashes have no pulse ACK or time stamp",
            hint="check the sync device answers pulses (`vpigeon device info`) and retry")
    is_rising = rec.edges[:, 0] == 1
    rising, extra = _match_rising(anchors, rec.edges[is_rising, 1].astype(float))
    # a flash's falling edge comes before the next flash's rising edge (or one flash period after its own)
    period_us = flash_every * 2 * half_frame_us
    limits = np.r_[rising[1:], np.nan]
    limits = np.where(np.isnan(limits), rising + period_us, limits)
    falling = _first_falling(rising, rec.edges[~is_rising, 1].astype(float), limits)
    matched = int(np.sum(~np.isnan(rising)))
    if matched < 3:
        raise CalibrationError(
            f"latency: the photodiode saw {matched} of {onsets.size} flashes",
            hint="tape the photodiode over the patch (render.photodiode_corner) and check its cable")
    pulse_stats = robust_stats(rising - pulse_us, outlier_k, "latency edge - pulse")
    present_stats = None if present_us is None else robust_stats(rising - present_us, outlier_k,
                                                                  "latency edge - present")
    durations = falling - rising
    duration_stats = robust_stats(durations, outlier_k, "flash duration") if np.sum(~np.isnan(durations)) >= 3 else None
    return LatencyCalibration(pulse_stats, present_stats, duration_stats, int(onsets.size), matched, extra,
                              float(refresh_hz), int(flash_every), url, float(clock_uncertainty_us))
