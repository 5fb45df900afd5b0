"""Smoke runs of ``vpigeon bench`` (the rig-loop benchmark): every field there, sane types.

Nothing here asserts a speed (speed lives in benchmarks/ and docs/performance.md).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks import cli as bench_cli
from benchmarks import report, rig_markdown
from controller.render.headless import egl_available
from conftest import require

_EGL_HINT = "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri"


def _check_stats(stats: dict) -> None:
    assert stats["n"] > 0
    for key in report.STATS:
        assert isinstance(stats[key], float) and np.isfinite(stats[key])
    assert stats["median_us"] <= stats["p99_us"] <= stats["p99_9_us"] <= stats["max_us"]


SERIAL_STAGES = {"model", "post_process", "render", "present", "pulse", "log_enqueue"}
PIPELINED_STAGES = {"content_lead", "render", "render_lead", "present", "pulse", "log_enqueue"}


def _check_variant(v: dict, frames: int, stages: set) -> None:
    assert v["frames"] == frames and 0 <= v["presented"] <= frames
    assert set(v["stages"]) == stages
    for stage in stages:
        if v["presented"]:
            _check_stats(v["stages"][stage])
    if v["presented"]:
        _check_stats(v["present_lateness"])
        _check_stats(v["wake_lateness"])
    assert isinstance(v["late"], int) and 0 <= v["late"] <= v["presented"]
    assert sum(v["dropped"]["by_reason"].values()) == v["dropped"]["loop_skipped"]
    _check_stats(v["cpu_per_frame"])
    assert v["cpu_per_frame"]["process_mean_us"] > 0
    assert isinstance(v["dropped"]["loop_skipped"], int)
    assert isinstance(v["dropped"]["grid_slots_without_new_frame"], int)
    mem = v["memory"]
    assert mem["peak_rss_bytes"] >= mem["rss_start_bytes"] > 0
    assert isinstance(mem["rss_end_bytes"], int)


def _check_report(res: dict, variants: set, frames: int, png) -> None:
    assert res["format"] == "vpigeon-bench-rig" and set(res["variants"]) == variants
    for name in variants - {"naive"}:
        _check_variant(res["variants"][name], frames, SERIAL_STAGES if name == "serial" else PIPELINED_STAGES)
        assert res["variants"][name]["totals"]["frames_logged"] == frames  # the session log has every slot
        t = res["targets"][name]
        assert {type(t[k]["reached"]) for k in t} == {bool}
    if {"ours", "serial"} <= variants:
        r = res["ratios"]["ours"]
        assert set(r["stages"]) == SERIAL_STAGES & PIPELINED_STAGES
        assert all(v is None or v > 0 for v in r["present_lateness"].values())
    if "naive" in variants:
        naive = res["variants"]["naive"]
        _check_variant(naive, naive["frames"], {"model", "post_process", "render", "present",
                                                "sync_enqueue", "log_enqueue"})
    assert res["machine"]["cpus"] >= 1 and res["info"]["gl"]["renderer"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_generate_sim_ours_serial_and_naive(tmp_path, capsys):
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(), _EGL_HINT)
    out = tmp_path / "bench.json"
    rc = bench_cli.main(["bench", "--seconds", "1", "--resolution", "96x64", "--naive-seconds", "0.5",
                         "--tracemalloc", "--json", str(out), "--out", str(tmp_path / "work"),
                         "--raw", str(tmp_path / "raw.npz")])
    assert rc == 0
    res = json.loads(out.read_text())
    _check_report(res, {"ours", "serial", "naive"}, 120, out.with_suffix(".png"))
    assert res["spec"]["mode"] == "generate" and res["info"]["sync_url"].startswith("sim://")
    assert res["variants"]["ours"]["totals"]["render_ahead"] == 2
    assert res["variants"]["serial"]["totals"]["render_ahead"] == 0
    with np.load(tmp_path / "raw.npz") as raw:
        assert raw["ours.started_ns"].shape == (120,) and raw["serial.stage.model"].dtype == np.int64
        assert raw["ours.stage.content_lead"].shape == (120,)
        assert len(raw["naive.started_ns"]) == res["variants"]["naive"]["frames"]
    traced = res["variants"]["ours"]["memory"]["tracemalloc"]
    assert isinstance(traced["growth_bytes"], int) and len(traced["top"]) >= 1
    text = capsys.readouterr().out
    assert "present_lateness" in text and "ours/serial" in text and "stage content_lead" in text
    assert rig_markdown.main(["rig_markdown", str(out)]) == 0
    tables = capsys.readouterr().out
    assert "| ours |" in tables and "| serial |" in tables and "| naive |" in tables


def test_bench_playback_host_firmware_under_load(tmp_path):
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(), _EGL_HINT)
    require("gcc and make (firmware host build)", bool(shutil.which("gcc") and shutil.which("make")),
            "apt-get install -y gcc make")
    out = tmp_path / "bench.json"
    rc = bench_cli.main(["bench", "rig", "--seconds", "1", "--resolution", "96x64", "--mode", "playback",
                         "--device", "host", "--load", "1", "--fifo", "on", "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    _check_report(res, {"ours", "serial"}, 120, out.with_suffix(".png"))
    assert res["info"]["sync_url"].startswith("/") and res["spec"]["load"] == 1
    if res["info"]["fifo_permitted"] is True:
        for name in ("ours", "serial"):
            assert res["variants"][name]["totals"]["realtime"]["sched_fifo"] is True


@pytest.mark.parametrize("tracker", ["sim", "lsl"])
def test_bench_closedloop_against_open_loop_with_sample_latencies(tmp_path, capsys, tracker):
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(), _EGL_HINT)
    out = tmp_path / "bench.json"
    rc = bench_cli.main(["bench", "--mode", "closedloop", "--tracker", tracker, "--tracker-hz", "250",
                         "--seconds", "1", "--resolution", "96x64", "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    _check_report(res, {"closedloop", "open"}, 120, out.with_suffix(".png"))
    assert res["spec"]["tracker"] == tracker and res["info"]["tracking_url"].startswith(f"{tracker}://")
    c = res["variants"]["closedloop"]["closed_loop"]
    assert c["frames"] == 120 and c["tracker"]["accepted"] > 0
    if c["receive_to_present"]["n"]:
        _check_stats(c["device_to_present"])
        _check_stats(c["receive_to_present"])
        assert c["device_to_present"]["median_us"] >= c["receive_to_present"]["median_us"]
    assert res["variants"]["open"]["closed_loop"] == {"frames": 0}  # generate: no closed-loop slot
    assert "receive_to_present_p99_le_12ms_zero_dropped" in res["targets"]["closedloop"]
    assert "ours/open" in capsys.readouterr().out


def test_bench_cli_keeps_named_benchmarks(capsys):
    assert bench_cli.main(["bench", "--help"]) == 0
    text = capsys.readouterr().out
    assert "model" in text and "rig" in text


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 200), min_size=1, max_size=100, unique=True))
def test_grid_slots_without_new_frame_counts_empty_slots(slots):
    period = 8_333_333
    presented = np.sort(np.array(slots, np.int64)) * period + 1000
    scheduled = np.arange(len(slots), dtype=np.int64) * period
    expected = max(slots) + 1 - len(slots)
    assert report.grid_slots_without_new_frame(scheduled, presented, period) == expected


def test_percentiles_and_ratios():
    s = report.percentiles_us(np.array([1000, 2000, 3000, 4000], np.int64))
    assert s["median_us"] == pytest.approx(2.5) and s["max_us"] == 4.0
    assert report.percentiles_us(np.array([], np.int64))["median_us"] is None
    assert report._ratio(1.0, 0) is None and report._ratio(1.0, 4.0) == 0.25


def testdrop_ratio_compares_rates_of_runs_of_different_length():
    """A 600 s run against a 120 s baseline: the ratio is of drop fractions, not counts."""
    ours = {"frames": 72000, "dropped": {"loop_skipped": 720}}
    serial = {"frames": 14400, "dropped": {"loop_skipped": 288}}
    variants = {"ours": ours, "serial": serial}
    assert report.drop_ratio(variants, "ours") == pytest.approx(0.5)
    assert report.drop_fraction(ours) == pytest.approx(0.01)
    assert report.drop_ratio({"ours": ours, "serial": {**serial, "dropped": {"loop_skipped": 0}}},
                             "ours") is None
