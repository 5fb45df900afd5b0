"""Clocks the rig loop waits on (all implement :class:`controller.interfaces.Clock`).

- :class:`MonotonicClock`: headless pacing. Sleeps (``clock_nanosleep`` via
  ``time.sleep``) until ``spin_ns`` before the deadline, then spins on
  ``time.monotonic_ns`` so the wake-up lateness is a few µs, not the
  ~0.2-1.7 ms of a plain sleep (docs/rig.md).
- :class:`VsyncClock`: a window with swap interval 1 paces the loop by
  itself: ``present()`` returns after the swap, so waiting is a no-op and the
  presented timestamps are the window target's.
- :class:`FakeClock`: time only moves when the code under test sleeps or a
  test advances it; used for exact, timing-free tests of the schedule.
"""

from __future__ import annotations

import time


class MonotonicClock:
    """Sleep-then-spin clock on ``time.monotonic_ns``.

    Parameters
    ----------
    spin_ns : int
        How long before a deadline the loop stops sleeping and starts to spin
        (ns). 300 µs covers the sleep overshoot measured on a loaded 2-core
        machine (REFERENCE.md).
    """

    def __init__(self, spin_ns: int = 300_000):
        self.spin_ns = int(spin_ns)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        remaining_ns = deadline_ns - time.monotonic_ns()
        if remaining_ns > self.spin_ns:
            time.sleep((remaining_ns - self.spin_ns) * 1e-9)
        while time.monotonic_ns() < deadline_ns:
            pass


class VsyncClock:
    """Clock of a vsync-locked window: the swap in ``present()`` does the waiting."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """No-op: the next ``present()`` blocks until the vertical blank."""


class FakeClock:
    """Deterministic clock for tests.

    ``sleep_until_ns`` jumps to the deadline; ``advance(ns)`` models work that
    takes time (e.g. an injected stall). ``cost_per_call_ns`` makes each
    ``now_ns`` call advance time, modelling per-stage work.

    Parameters
    ----------
    start_ns : int
        Initial time (ns).
    cost_per_call_ns : int
        Time added after every ``now_ns`` call (ns).
    """

    def __init__(self, start_ns: int = 1_000_000_000, cost_per_call_ns: int = 0):
        self.t_ns = int(start_ns)
        self.cost_per_call_ns = int(cost_per_call_ns)

    def now_ns(self) -> int:
        t_ns = self.t_ns
        self.t_ns += self.cost_per_call_ns
        return t_ns

    def sleep_until_ns(self, deadline_ns: int) -> None:
        if deadline_ns > self.t_ns:
            self.t_ns = int(deadline_ns)

    def advance(self, duration_ns: int) -> None:
        self.t_ns += int(duration_ns)
