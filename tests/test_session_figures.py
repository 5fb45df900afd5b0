"""The numbers behind `session list` / `session report`: drop batches and causes, lateness, verdict, end."""

from __future__ import annotations

import numpy as np
import pytest

from controller.config import ReportConfig, from_dict
from controller.session_figures import drop_batches, drop_cause, mode_spans, session_figures, verdict_line
from controller.session_stats import CUT_OFF, lateness_ns, session_end, verdict_checks
from vpigeon.errors import ConfigError

P = 8_333_333  # ns, 120 Hz


def _frames(n: int, drops=(), late=(), work_ns=1_000_000) -> dict:
    """A session's frame columns: slot k due at k*P, presented 1 ms after its start unless dropped/late."""
    k = np.arange(n, dtype=np.int64)
    sched = k * P
    started = sched.copy()
    pose, render = started + 100_000, started + work_ns - 200_000
    presented = started + work_ns
    for j in late:
        presented[j] += 2 * P
    dropped = np.zeros(n, np.int64)
    for j in drops:
        dropped[j] = 1
    f = {"frame_id": k, "scheduled_ns": sched, "started_ns": started, "pose_ready_ns": pose,
         "render_done_ns": render, "presented_ns": presented, "pulse_ns": presented + 10_000,
         "dropped": dropped, "mode": np.zeros(n, np.int64), "patch_on": k % 2,
         "device_pulse_us": np.where(dropped == 0, k * 8333, -1),
         "device_pulse_host_ns": np.where(dropped == 0, presented + 60_000, -1),
         "photodiode_us": np.full(n, -1), "photodiode_host_ns": np.full(n, -1),
         "world_pos_mm": np.zeros((n, 4, 3), np.float32)}
    for col in ("presented_ns", "pulse_ns", "render_done_ns"):
        f[col] = np.where(dropped == 1, -1, f[col])
    return f


def test_drop_batches_split_by_detection_time():
    dropped = np.array([0, 1, 1, 0, 1, 1, 1, 0], bool)
    started = np.array([0, 5, 5, 9, 12, 12, 20, 21])
    assert drop_batches(dropped, started) == [(1, 2), (4, 2), (6, 1)]


def test_drop_causes():
    f = _frames(10, drops=(5, 6))
    events = [{"kind": "stall", "frame_id": 4, "host_ns": None, "detail": {"ms": 30.0}}]
    assert drop_cause(f, events, 5, P) == "injected stall (30.0 ms)"
    f["render_done_ns"][4] = f["pose_ready_ns"][4] + 20_000_000  # frame 4 rendered for 20 ms
    f["presented_ns"][4] = f["render_done_ns"][4] + 100_000
    f["pulse_ns"][4] = f["presented_ns"][4]
    assert drop_cause(f, [], 5, P) == "slow render in frame 4 (20.0 ms)"
    g = _frames(10, drops=(5,))
    g["started_ns"][5] = g["pulse_ns"][4] + 3 * P  # the loop woke 25 ms after frame 4 ended
    assert drop_cause(g, [], 5, P).startswith("loop not scheduled for 25.0 ms after frame 4")
    disconnect = [{"kind": "device_disconnect", "frame_id": None, "host_ns": int(g["started_ns"][5]) - 10,
                   "detail": {}}]
    assert drop_cause(g, disconnect, 5, P) == "sync device disconnected"


def test_figures_lateness_late_and_verdict():
    f = _frames(1000, drops=(10, 11), late=(20,))
    late = lateness_ns(f)
    assert len(late) == 998 and late.min() == 1_000_000 and late.max() == 1_000_000 + 2 * P
    events = [{"kind": "mode", "frame_id": 0, "host_ns": 0, "detail": {"mode": "generate"}},
              {"kind": "session_end", "frame_id": 1000, "host_ns": 0, "detail": {"reason": "stop"}}]
    meta = {"period_ns": P, "log_stats": {}}
    fig = session_figures(f, meta, events, vars(ReportConfig()))
    assert fig["dropped"] == 2 and fig["late"] == 1 and fig["end"] == "stop" and not fig["cut_off"]
    assert fig["drop_fraction"] == pytest.approx(0.002) and fig["missing_ack_fraction"] == 0
    assert not fig["usable"]  # 0.2 % drops > 0.1 %
    assert verdict_line(fig).startswith("NOT usable: drop fraction 0.002 > 0.001")
    lax = {**vars(ReportConfig()), "max_drop_fraction": 0.01, "max_late_fraction": 0.01}
    fig = session_figures(f, meta, events, lax)
    assert fig["usable"] and verdict_line(fig) == "usable"
    cut = session_figures(f, {"period_ns": P}, events[:1], lax)
    assert cut["cut_off"] and "cut off" in verdict_line(cut) and cut["usable"]


def test_session_end_and_checks():
    end = [{"kind": "session_end", "detail": {"reason": "fault"}}]
    assert session_end(end, {"log_stats": {}}) == "fault"
    assert session_end(end, {}) == CUT_OFF and session_end([], {"log_stats": {}}) == CUT_OFF
    (check,) = verdict_checks({"p99_lateness_ms": None}, {"max_p99_lateness_ms": 8.0})
    assert check.ok  # not measured: not failed


def test_mode_spans():
    f = {"mode": np.array([0, 0, 1, 1, 1, 2])}
    assert mode_spans(f) == [("generate", 0, 2), ("playback", 2, 5), ("hold", 5, 6)]


def test_report_and_label_config_keys_are_validated():
    cfg = from_dict({"report": {"max_p99_lateness_ms": 4}, "session": {"subject": "P1"}})
    assert cfg.report.max_p99_lateness_ms == 4.0 and cfg.session.subject == "P1"
    with pytest.raises(ConfigError, match="report.max_drop_fraction"):
        from_dict({"report": {"max_drop_fraction": 2.0}})
    with pytest.raises(ConfigError, match="report.max_late_fraction"):
        from_dict({"report": {"max_late_fraction": float("nan")}})
    with pytest.raises(ConfigError, match="session.subject"):
        from_dict({"session": {"subject": "a\nb"}})
    with pytest.raises(ConfigError, match="unknown key report.max_drops"):
        from_dict({"report": {"max_drops": 1}})
