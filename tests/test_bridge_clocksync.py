"""Unwrapping of device timestamps and the PING/PONG clock sync (firmware_bridge.clocksync)."""

from __future__ import annotations

import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_bridge.clocksync import ClockSync, PingSample, Unwrapper32


@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 2**31 - 1), min_size=1, max_size=50))
def test_unwrap_recovers_64_bit_time(t0, steps):
    u = Unwrapper32()
    t = t0
    assert u.unwrap(t0) == t0
    for step in steps:
        t += step
        assert u.unwrap(t % 2**32) == t


def test_unwrap_slightly_older_timestamp_maps_before_not_after():
    u = Unwrapper32()
    u.unwrap(2**32 - 10)
    assert u.unwrap(5) == 2**32 + 5  # wrapped forward
    assert u.unwrap(2**32 - 3) == 2**32 - 3  # older than newest, across the wrap: before it
    assert u.unwrap(20) == 2**32 + 20


def _exchanges(n, offset_us, drift_ppm, seed, span_s=20.0):
    """Synthetic PING/PONG samples: one-way delays 100 µs + exponential queueing, asymmetric."""
    rng = random.Random(seed)
    rate = 1 + drift_ppm * 1e-6
    out = []
    for i in range(n):
        h0 = 10**12 + int(i * span_s / n * 1e9)
        d_up = 100_000 + int(rng.expovariate(1 / 300_000))
        turnaround = 30_000
        d_down = 100_000 + int(rng.expovariate(1 / 300_000))
        t1 = offset_us + int((h0 + d_up) * rate) // 1000
        t2 = t1 + turnaround // 1000
        h3 = h0 + d_up + turnaround + d_down
        out.append(PingSample(h0, t1, t2, h3))
    return out


@pytest.mark.parametrize("drift_ppm", [0.0, 80.0, -250.0])
def test_clock_sync_recovers_offset_and_drift(drift_ppm):
    cs = ClockSync()
    offset_us, rate = 3_000_000_000, 1 + drift_ppm * 1e-6
    samples = _exchanges(64, offset_us, drift_ppm, seed=int(drift_ppm))
    for s in samples:
        cs.add(s)
    assert cs.ready and cs.n_samples == 64
    assert abs(cs.drift_ppm - drift_ppm) < 20
    for host_ns in (10**12 + 5 * 10**9, 10**12 + 19 * 10**9):
        dev_us = offset_us + int(host_ns * rate) // 1000
        err = abs(cs.to_host_ns(dev_us) - host_ns)
        assert err <= cs.uncertainty_at_ns(dev_us), (err, cs.uncertainty_at_ns(dev_us))
    # at the newest sample of an even spread, the bound is about 2.5x the mean half-RTT of the samples used
    half_used = sorted(x.rtt_ns for x in samples)[31] / 2
    assert cs.min_rtt_ns / 2 < cs.uncertainty_ns < 3 * half_used


def test_the_uncertainty_covers_a_fit_of_asymmetric_round_trips():
    """One quick symmetric exchange, the rest slow on the way up: every offset but one is 200 µs off.

    Half the *smallest* RTT (100 µs) would understate the error of the fit (~190 µs);
    half the largest RTT of the samples used bounds it.
    """
    cs = ClockSync()
    samples = [PingSample(10**12, 10**9 + 100, 10**9 + 100, 10**12 + 200_000)]  # 100 µs each way
    for i in range(1, 64):
        h0 = 10**12 + i * 10**9 // 4
        t = 10**9 + (h0 - 10**12 + 500_000) // 1000  # 500 µs up
        samples.append(PingSample(h0, t, t, h0 + 600_000 + i))  # 100 µs down
    for s in samples:
        cs.add(s)
    err = abs(cs.to_host_ns(10**9 + 8_000_000) - (10**12 + 8 * 10**9))
    assert err > cs.min_rtt_ns / 2  # what the old bound promised
    assert err <= cs.uncertainty_at_ns(10**9 + 8_000_000)


def _burst_then_periodic(seed, rate=1.0, offset_us=12_345, n_periodic=40):
    """A connect burst (8 exchanges 2 ms apart), then one a second: queueing mostly on the way out, as in the soak.

    Yields (sample, device_us -> true host ns) for each exchange.
    """
    rng = random.Random(seed)
    t0 = 10**12
    times = [t0 + i * 2_000_000 for i in range(8)] + [t0 + 50_000_000 + k * 10**9 for k in range(1, n_periodic)]
    for h0 in times:
        d_up = rng.choice([20_000, 60_000, 150_000, 400_000]) + rng.randrange(30_000)
        d_down = 20_000 + rng.randrange(30_000)
        t1 = offset_us + int((h0 + d_up) * rate) // 1000
        t2 = t1 + 50
        h3 = t0 + int((t2 - offset_us) * 1000 / rate) - t0 + d_down
        yield PingSample(h0, t1, t2, h3)


@pytest.mark.parametrize("seed", range(20))
def test_the_bound_holds_after_a_connect_burst_up_to_a_second_past_the_newest_exchange(seed):
    """The soak's late edges: 8 quick burst exchanges and one far slow one fixed the slope, and the
    mapping ran 0.2 ms off within a second while the stated uncertainty was 80 µs."""
    cs = ClockSync()
    for s in _burst_then_periodic(seed):
        cs.add(s)
        for ahead_ns in (0, 300_000_000, 990_000_000):
            host_ns = s.h3_ns + ahead_ns
            dev_us = 12_345 + host_ns // 1000
            err_ns = abs(cs.to_device_us(host_ns) - dev_us) * 1000
            assert err_ns <= cs.uncertainty_at_ns(dev_us), (err_ns, cs.uncertainty_at_ns(dev_us))


def test_the_connect_burst_counts_once_in_the_fit():
    cs = ClockSync()
    burst = list(_burst_then_periodic(0))[:8]
    for s in burst:
        cs.add(s)
    assert cs.n_samples == 8  # all kept, but one group: the rate is not fitted from them
    assert cs.drift_ppm == 0.0 and cs.min_rtt_ns == min(s.rtt_ns for s in burst)


def test_a_reconnect_keeps_the_fitted_rate_until_another_device_answers():
    """300 ppm fast: the next connection's first exchanges map with the last rate, not with 1."""
    cs = ClockSync()
    for s in _burst_then_periodic(1, rate=1 + 300e-6):
        cs.add(s)
    assert abs(cs.drift_ppm - 300) < 20
    cs.reset()
    first = next(_burst_then_periodic(2, rate=1 + 300e-6))
    cs.add(first)
    assert abs(cs.drift_ppm - 300) < 20
    prior_bound = cs.uncertainty_at_ns(first.t1_us + 2_000_000)
    cs.forget_rate()
    cs.reset()
    cs.add(first)
    assert cs.drift_ppm == 0.0
    assert cs.uncertainty_at_ns(first.t1_us + 2_000_000) > 5 * prior_bound  # a resonator's 0.5 %: ~10 ms at 2 s


def test_clock_sync_single_sample_and_reset():
    cs = ClockSync()
    assert cs.to_host_ns(5) == -1 and cs.uncertainty_ns == float("inf")
    cs.add(PingSample(1_000_000, 500, 510, 1_300_000))
    assert cs.ready and cs.min_rtt_ns == 290_000
    # midpoint 1.15 ms host <-> 505 µs device
    assert cs.to_host_ns(505) == 1_150_000
    cs.add(PingSample(10, 0, 0, 5))  # impossible (negative RTT): ignored
    assert cs.n_samples == 1
    cs.reset()
    assert not cs.ready


def test_before_the_rate_is_fitted_the_quickest_exchange_alone_gives_the_offset():
    """A second exchange 30 ms slow on the way up must not drag the offset by 15 ms (the soak's -7.4 ms)."""
    cs = ClockSync()
    quick = PingSample(10**12, 5_000, 5_000, 10**12 + 100_000)  # 50 µs each way: device 5,000 µs = host 1e12 + 50 µs
    slow = PingSample(10**12 + 10**9, 1_005_000 + 30_000, 1_005_000 + 30_000, 10**12 + 10**9 + 30_100_000)
    cs.add(quick)
    cs.add(slow)
    assert not cs.rate_fitted
    dev_us = 1_500_000
    true_host_ns = 10**12 + 50_000 + (dev_us - 5_000) * 1000
    err_ns = abs(cs.to_host_ns(dev_us) - true_host_ns)
    assert err_ns <= 60_000 and err_ns <= cs.uncertainty_at_ns(dev_us)
