"""Measured refresh and phase lock, on fake swap clocks (no display needed), and the flip counter."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from controller.clock import VsyncClock
from controller.records import PresentSource
from controller.render.flip import FlipCounter
from controller.render.refresh import check_timing, measure_timing, schedule_rate
from controller.schedule import FrameSchedule, anchor_schedule
from vpigeon.errors import RenderError

T0 = 5_000_000_000


def host_swaps(rate_hz: float, n: int, jitter_ns: float = 150_000, miss_every: int = 0, seed: int = 0):
    """Post-swap host times of a vsync display at ``rate_hz``: vblank + latency + jitter, some misses."""
    rng = np.random.default_rng(seed)
    vblank = np.arange(n) + (np.arange(n) // miss_every if miss_every else 0)
    times = T0 + vblank * (1e9 / rate_hz) + 300_000 + rng.uniform(0, jitter_ns, n)
    return times.astype(np.int64), vblank


def test_host_times_of_a_119_88_hz_display_give_120000_over_1001():
    times, _ = host_swaps(120000 / 1001, 120, miss_every=17)
    t = measure_timing(times, None, 120.0)
    assert t.paced and t.source == "host"
    assert t.measured_hz == pytest.approx(119.88, rel=1e-4)
    assert t.rate == Fraction(120000, 1001)
    assert t.mismatch == pytest.approx(0.001, abs=1e-4)


def test_driver_ust_msc_with_a_jump_measures_the_period_exactly():
    msc = np.array([100, 101, 102, 104, 105, 106, 107, 108, 109, 111])
    ust = (T0 + (msc - 100) * 1e9 / 144).astype(np.int64)
    t = measure_timing(ust, msc, 144.0)
    assert t.source == "driver" and t.paced and t.rate == 144
    assert t.vblank_ns == pytest.approx(ust[-1], abs=2)
    assert check_timing(t, False, "'DP-1'") is t


def test_the_mode_line_rate_wins_when_it_agrees():
    mode = Fraction(148_351_648, 2200 * 1125)  # 59.94 Hz as the mode line says it
    times, _ = host_swaps(float(mode), 60)
    assert measure_timing(times, None, 59.94, mode).rate == mode
    assert schedule_rate(143.9821) == Fraction(1439821, 10000)  # no standard rate near: as measured


def test_unpaced_swaps_are_refused_naming_both_then_allowed_on_the_configured_rate(caplog):
    rng = np.random.default_rng(1)
    times = (T0 + np.cumsum(rng.uniform(300_000, 3_000_000, 400))).astype(np.int64)  # Xvfb-like
    t = measure_timing(times, None, 120.0)
    assert not t.paced and t.rate is None and t.phase_lock(T0 + 123) == T0 + 123
    with pytest.raises(RenderError, match="not paced by a vblank") as info:
        check_timing(t, False, "':0.0/screen'")
    assert "display.refresh_hz = 120" in str(info.value)
    assert "display.allow_refresh_mismatch = true" in info.value.hint
    assert check_timing(t, True, "':0.0/screen'") is t
    assert "scheduling on the configured 120 Hz" in caplog.text


def test_a_60_hz_display_configured_at_120_is_refused_or_runs_on_60():
    times, _ = host_swaps(60.0, 60)
    t = measure_timing(times, None, 120.0)
    with pytest.raises(RenderError, match=r"measured 60\.\d+ Hz .*differs from display\.refresh_hz = 120 by"):
        check_timing(t, False, "'HDMI-1'")
    assert check_timing(t, True, "'HDMI-1'").rate == 60


def test_phase_lock_puts_slot_0_on_a_vblank_of_the_measured_grid():
    times, vblank = host_swaps(120000 / 1001, 120, jitter_ns=0)
    t = measure_timing(times, None, 120.0)
    configured = FrameSchedule(0, 120.0)
    now = int(times[-1]) + 1_234_567
    s = anchor_schedule(configured, now, 3, t)
    assert s.rate == Fraction(120000, 1001) and s.t0_ns >= now + 3 * s.period_ns
    period = 1e9 * 1001 / 120000
    phase = (s.t0_ns - times[0]) / period
    assert abs(phase - round(phase)) < 1e-3  # on the grid of the measured vblanks
    assert s.t0_ns - (now + 3 * s.period_ns) < s.period_ns + 1
    # without a timing: the configured rate, no lock (the headless loop)
    plain = anchor_schedule(configured, now, 3)
    assert plain.t0_ns == now + 3 * configured.period_ns and plain.rate == 120


def test_too_few_swaps_is_an_error():
    with pytest.raises(RenderError, match="only 3 swaps"):
        measure_timing(np.array([1, 2, 3]), None, 120.0)


def test_vsync_clock_drops_its_lead_when_the_swap_is_not_paced():
    clock = VsyncClock(lead_ns=6_000_000)
    clock.set_paced(False)
    assert clock.lead_ns == 0
    clock.set_paced(True)
    assert clock.lead_ns == 6_000_000


class _MscTarget:
    present_source = PresentSource.DRIVER

    def __init__(self):
        self.present_msc = -1


def test_flip_counter_counts_vblanks_taken_from_the_following_slots():
    target = _MscTarget()
    flips = FlipCounter(target)
    seen = []
    for slot, msc in ((0, 500), (1, 501), (2, 503), (4, 504), (5, 505), (6, 508)):
        target.present_msc = msc
        seen.append(flips.missed(slot))
    assert seen == [0, 0, 1, 0, 0, 2]
    assert flips.source() == PresentSource.DRIVER
    target.present_msc = -1
    assert flips.missed(7) == 0  # no counter this frame: nothing known


def test_flip_counter_of_a_target_without_vblank_counts():
    flips = FlipCounter(object())
    assert flips.missed(3) == 0 and flips.source() == PresentSource.HOST
