"""The frame schedule: absolute deadlines ``t0 + k * T`` that never slip.

The period is kept as an exact fraction of a second (``Fraction(1, 120)``),
so deadlines are integer ns computed from ``k`` alone and never accumulate
rounding drift, whatever the run length.

Skip-or-repeat policy (the rig **skips**): slot ``k`` is dropped when the
loop is ready to start it more than ``drop_threshold * T`` after its
deadline. A dropped slot is not rendered, presented or pulsed, but its
content is still computed and logged (``dropped = 1``), so the content of
every later frame is exactly what it would have been without the drop (the
bird does not fall behind in time, it jumps like a video player that drops
frames) and replay stays bit-exact. The previous image stays on screen for
the dropped slot (a window repeats the last swap by itself); the schedule
is never re-anchored. All slots missed at the moment of the check are dropped
in one batch; the slot right after a batch is shown even if computing the
batch made it late (so drops cannot cascade into a frozen display); its
lateness is logged and counted as ``late`` in the session summary.
"""

from __future__ import annotations

from fractions import Fraction

NS_PER_S = 1_000_000_000


def exact_rate(rate_hz: float | Fraction, max_denominator: int = 1001) -> Fraction:
    """The rate as a fraction (``119.88`` -> ``120000/1001``; a Fraction is kept as it is)."""
    if not rate_hz > 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate_hz!r}")
    if isinstance(rate_hz, Fraction):
        return rate_hz
    return Fraction(rate_hz).limit_denominator(max_denominator)


class FrameSchedule:
    """Absolute deadlines of display slots.

    Parameters
    ----------
    t0_ns : int
        Deadline of slot 0 (host monotonic ns).
    rate_hz : float or Fraction
        Display refresh rate (Hz); a float is made exact by :func:`exact_rate`.
    drop_threshold : float
        Lateness, as a fraction of the period, beyond which a slot is dropped.
    """

    def __init__(self, t0_ns: int, rate_hz: float | Fraction, drop_threshold: float = 0.5):
        self.t0_ns = int(t0_ns)
        self.drop_threshold = float(drop_threshold)
        rate = exact_rate(rate_hz)
        self.rate = rate  # exact
        self.rate_hz = float(rate)
        self._num = NS_PER_S * rate.denominator  # deadline = t0 + k * num // den
        self._den = rate.numerator
        self.period_ns = NS_PER_S * rate.denominator // rate.numerator
        self.threshold_ns = int(drop_threshold * self.period_ns)

    def deadline_ns(self, k: int) -> int:
        """Scheduled start of slot ``k`` (ns)."""
        return self.t0_ns + k * self._num // self._den

    def slots_due_by(self, t_ns: int) -> int:
        """How many slots have their deadline at or before ``t_ns`` (0 before slot 0)."""
        if t_ns < self.t0_ns:
            return 0
        # k is due when floor(k num / den) <= t - t0, i.e. k num < (t - t0 + 1) den
        return ((t_ns - self.t0_ns + 1) * self._den + self._num - 1) // self._num

    def is_missed(self, k: int, now_ns: int) -> bool:
        """True when slot ``k`` can no longer be shown at ``now_ns``."""
        return now_ns > self.deadline_ns(k) + self.threshold_ns

    def first_playable(self, k: int, now_ns: int) -> int:
        """The first slot ``>= k`` that is not missed at ``now_ns``."""
        if not self.is_missed(k, now_ns):
            return k
        # smallest j with t0 + j*num//den + thr >= now  (bisect-free closed form + fix-up)
        j = max(k, ((now_ns - self.threshold_ns - self.t0_ns) * self._den) // self._num)
        while self.is_missed(j, now_ns):
            j += 1
        while j > k and not self.is_missed(j - 1, now_ns):
            j -= 1
        return j


def anchor_schedule(schedule: FrameSchedule, now_ns: int, lead_slots: int, timing=None) -> FrameSchedule:
    """The session's schedule: slot 0 ``lead_slots`` periods after ``now_ns``.

    With a measured display ``timing`` (:class:`controller.render.refresh.DisplayTiming`)
    that was paced by a vblank, the schedule runs on the measured rate and slot 0 is
    put on a vblank (phase lock); otherwise on ``schedule``'s (configured) rate.
    """
    rate = schedule.rate if timing is None or timing.rate is None else timing.rate
    period_ns = NS_PER_S * rate.denominator // rate.numerator
    t0_ns = now_ns + lead_slots * period_ns
    if timing is not None:
        t0_ns = timing.phase_lock(t0_ns)
    return FrameSchedule(t0_ns, rate, schedule.drop_threshold)
