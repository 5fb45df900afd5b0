"""Hypothesis tests of the frame schedule: absolute deadlines, no drift, exact drop rule."""

from fractions import Fraction

from hypothesis import given, strategies as st

from controller.schedule import FrameSchedule, exact_rate

rates = st.sampled_from([60.0, 75.0, 100.0, 119.88, 120.0, 143.856, 144.0, 240.0])
frames = st.integers(min_value=0, max_value=10**9)  # 10^9 frames at 120 Hz is ~96 days
t0s = st.integers(min_value=0, max_value=2**62)


@given(t0s, rates, frames)
def test_deadline_is_exact_fraction_no_drift(t0, rate, k):
    sched = FrameSchedule(t0, rate)
    exact = Fraction(t0) + k * Fraction(10**9) / exact_rate(rate)
    assert 0 <= exact - sched.deadline_ns(k) < 1  # floor of the exact value: error < 1 ns, never grows


@given(t0s, rates, st.integers(0, 10**6))
def test_deadlines_strictly_increase_by_a_period(t0, rate, k):
    sched = FrameSchedule(t0, rate)
    step = sched.deadline_ns(k + 1) - sched.deadline_ns(k)
    assert sched.period_ns <= step <= sched.period_ns + 1


@given(t0s, rates, st.integers(0, 10**6), st.integers(0, 10**9), st.floats(0.05, 1.0))
def test_first_playable_is_the_first_not_missed(t0, rate, k, late_ns, threshold):
    sched = FrameSchedule(t0, rate, threshold)
    now = sched.deadline_ns(k) + late_ns
    j = sched.first_playable(k, now)
    assert j >= k and not sched.is_missed(j, now)
    assert all(sched.is_missed(i, now) for i in range(k, min(j, k + 2000)))
    assert now <= sched.deadline_ns(j) + sched.threshold_ns


@given(t0s, rates, st.integers(0, 10**6))
def test_on_time_is_never_missed(t0, rate, k):
    sched = FrameSchedule(t0, rate)
    assert not sched.is_missed(k, sched.deadline_ns(k))
    assert not sched.is_missed(k, sched.deadline_ns(k) + sched.threshold_ns)
    assert sched.is_missed(k, sched.deadline_ns(k) + sched.threshold_ns + 1)
