"""Smoke run of ``vpigeon bench timing`` (the timing targets kept out of the tests): fields, not speed."""

from __future__ import annotations

import json

import pytest

from benchmarks import cli as bench_cli
from benchmarks import timing_targets


def test_timing_benchmark_reports_each_target(capsys):
    assert bench_cli.main(["bench", "timing", "session-flush", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    row = res["checks"]["session-flush"]["max_visible_after_s"]
    assert row["measured"] > 0 and row["target"] == "<= 0.3" and isinstance(row["ok"], bool)
    assert res["wall_s"] > 0 and res["cpu_s"] > 0 and res["load_burners"] == 0
    assert timing_targets.missed({"checks": {"x": {"a": {"ok": False}, "skipped": "why"}}}) == ["x.a"]
    assert set(timing_targets.CHECKS) == {"clock-report", "latency-map", "session-flush", "simavr-clock",
                                          "daemon-stall"}


def test_unknown_check_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        bench_cli.main(["bench", "timing", "nope"])
    assert exc.value.code == 2
    assert "unknown check" in capsys.readouterr().err
