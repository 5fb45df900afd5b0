"""Clocks the rig loop waits on (all implement :class:`controller.interfaces.Clock`).

- :class:`MonotonicClock`: headless pacing. Sleeps (``clock_nanosleep`` via
  ``time.sleep``) until ``spin_ns`` before the deadline, then spins on
  ``time.monotonic_ns`` so the wake-up lateness is a few µs, not the
  ~0.2-1.7 ms of a plain sleep (docs/rig.md).
- :class:`VsyncClock`: a window with swap interval 1 is paced by its swap:
  ``present()`` returns after the vertical blank and its timestamp is the
  window target's. The clock wakes the loop ``lead_ns`` before each deadline
  (default 3/4 of a period) so the frame is swapped in time for that vblank
  (the schedule is phase-locked to the vblanks, so deadline = vblank). When
  the measured refresh shows that the swap does not wait for a vblank (vsync
  off, Xvfb), the window target calls :meth:`VsyncClock.set_paced` with False
  and the clock wakes at the deadline itself: waking early would present
  early.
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


class VsyncClock(MonotonicClock):
    """Clock of a vsync-locked window: wake ``lead_ns`` early, the swap does the rest.

    Parameters
    ----------
    lead_ns : int
        How long before a deadline the loop starts the frame (ns).
    """

    def __init__(self, lead_ns: int = 6_250_000, spin_ns: int = 300_000):
        super().__init__(spin_ns)
        self.paced_lead_ns = self.lead_ns = int(lead_ns)

    def set_paced(self, paced: bool) -> None:
        """Whether the display's swap waits for a vblank (False: no lead, wake at the deadline)."""
        self.lead_ns = self.paced_lead_ns if paced else 0

    def sleep_until_ns(self, deadline_ns: int) -> None:
        super().sleep_until_ns(deadline_ns - self.lead_ns)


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
