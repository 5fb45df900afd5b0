"""The sync reader's read timeout: short near a PING and near the liveness deadline (hostlink)."""

import pytest

from firmware_bridge.hostlink import PING_POLL_S, READ_TIMEOUT_S, read_timeout_s

MS = 1_000_000


@pytest.mark.parametrize("ping_due_s, left_ns, expected", [
    (1.0, 200 * MS, READ_TIMEOUT_S),      # nothing near: the slow cadence
    (1.0, None, READ_TIMEOUT_S),          # liveness not checked
    (0.01, 200 * MS, PING_POLL_S),        # a PING due within one read
    (-0.5, None, PING_POLL_S),            # a PING overdue
    (1.0, 40 * MS, PING_POLL_S),          # the liveness deadline within one read
    (1.0, -3 * MS, PING_POLL_S),          # past it (the check runs after this read)
    (1.0, 50 * MS, READ_TIMEOUT_S),       # exactly one read away: a read ends on it
])
def test_read_timeout(ping_due_s, left_ns, expected):
    assert read_timeout_s(ping_due_s, left_ns) == expected


def test_a_silent_device_is_checked_within_a_short_poll_of_its_deadline():
    """Walk the reader's reads through a silence: the first check past the deadline is < 1 poll late."""
    liveness_ns, now_ns, checks = 300 * MS, 0, []
    while now_ns <= liveness_ns:
        now_ns += int(read_timeout_s(10.0, liveness_ns - now_ns) * 1e9)
        checks.append(now_ns)
    assert checks[-1] - liveness_ns <= PING_POLL_S * 1e9
    assert len(checks) < liveness_ns / (PING_POLL_S * 1e9)  # and not polled fast all the way
