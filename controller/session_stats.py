"""Facts about a session that the list, the report and the verdict share (one definition each).

- **lateness** of a shown frame: ``presented_ns - scheduled_ns`` (how long
  after its slot's deadline the frame was on screen, host clock);
- **late**: a shown frame whose lateness exceeds :data:`LATE_AFTER_PERIODS`
  display periods (it appeared at least one refresh after its slot);
- **end** of a session: ``stop`` / ``shutdown`` (clean: a ``session_end``
  event and the log's closing ``log_stats``), ``fault`` (the loop failed), or
  ``cut off`` (neither: the process was killed, e.g. ``kill -9`` or power
  loss; the last flush interval may be missing).
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: a shown frame is late when presented more than this many periods after its slot
LATE_AFTER_PERIODS = 1.0
CLEAN_ENDS = ("stop", "shutdown")
CUT_OFF = "cut off"


def late_threshold_ns(period_ns: int) -> int:
    return int(LATE_AFTER_PERIODS * period_ns)


def lateness_ns(frames: dict) -> np.ndarray:
    """(n_shown,) int64 ``presented_ns - scheduled_ns`` of the shown frames."""
    shown = (frames["dropped"] == 0) & (frames["presented_ns"] >= 0)
    return (frames["presented_ns"] - frames["scheduled_ns"])[shown]


def session_end(events: list[dict], meta: dict) -> str:
    """``stop``, ``shutdown``, ``fault`` or :data:`CUT_OFF` (see the module docstring)."""
    ends = [e for e in events if e["kind"] == "session_end"]
    if not ends or "log_stats" not in meta:
        return CUT_OFF
    return str(ends[-1]["detail"].get("reason", "?"))


def modes_played(events: list[dict]) -> list[str]:
    """The modes of a session in the order first used."""
    out: list[str] = []
    for e in events:
        mode = e["detail"].get("mode") if e["kind"] == "mode" else None
        if mode and mode not in out:
            out.append(mode)
    return out


@dataclasses.dataclass(frozen=True)
class Check:
    """One verdict criterion: ``value`` against ``limit`` (usable when value <= limit)."""

    name: str
    value: float | None
    limit: float
    unit: str = ""

    @property
    def ok(self) -> bool:
        return self.value is None or self.value <= self.limit


def verdict_checks(figures: dict, thresholds: dict) -> list[Check]:
    """The checks of the verdict line from a report's figures and the ``[report]`` thresholds.

    ``figures`` has ``drop_fraction``, ``late_fraction``, ``p99_lateness_ms``,
    ``missing_ack_fraction``, ``missing_photodiode_fraction`` (None where not measured).
    """
    names = (("drop fraction", "drop_fraction", "max_drop_fraction", ""),
             ("late fraction", "late_fraction", "max_late_fraction", ""),
             ("p99 lateness", "p99_lateness_ms", "max_p99_lateness_ms", " ms"),
             ("missing ACK fraction", "missing_ack_fraction", "max_missing_ack_fraction", ""),
             ("missing photodiode fraction", "missing_photodiode_fraction",
              "max_missing_photodiode_fraction", ""))
    return [Check(label, figures.get(key), float(thresholds[limit]), unit)
            for label, key, limit, unit in names if limit in thresholds]
