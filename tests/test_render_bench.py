"""The render benchmark runs and reports its numbers (no speed asserts: speed lives in benchmarks/)."""

from __future__ import annotations

import json

from benchmarks import render_speed
from benchmarks.cli import BENCHMARKS
from controller.render.headless import egl_available
from conftest import require

MEASURES = ("draw_ms", "draw_finish_ms", "cpu_ms", "readback_ms")


def test_render_benchmark_reports_both_paths_side_by_side(tmp_path, capsys):
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(),
            "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri")
    out = tmp_path / "bench.json"
    assert render_speed.main(["render_speed", "--frames", "4", "--warmup", "2", "--resolutions",
                              "64x48", "--samples", "0,4", "--readback-every", "10",
                              "--json", str(out)]) == 0
    results = json.loads(out.read_text())
    assert [(r["samples"], r["path"]) for r in results] == [
        (0, "dirty"), (0, "full"), (4, "dirty"), (4, "full")]
    for r in results:
        assert r["size_px"] == [64, 48] and r["frames"] == 4
        for key in MEASURES:
            stats = r[key]
            assert 0 < stats["median"] <= stats["p99"] <= stats["p99.9"] <= stats["max"]
        assert r["draw_finish_ms"]["median"] >= r["draw_ms"]["median"]
    table = capsys.readouterr().out
    assert "64x48" in table and "dirty" in table and "full" in table and "p99.9" in table


def test_walk_poses_pace_to_and_fro():
    poses = render_speed.walk_poses(960)            # 8 s at 120 Hz: two round trips
    x = [float(pos[0, 0]) for pos, _ in poses]
    assert min(x) >= -150.5 and max(x) <= 150.5 and max(x) - min(x) > 290
    assert abs(x[1] - x[0] - 150.0 / 120.0) < 1e-3  # 150 mm/s


def test_unknown_path_is_refused(capsys):
    import pytest

    with pytest.raises(SystemExit):
        render_speed.main(["render_speed", "--paths", "sideways"])
    assert "sideways" in capsys.readouterr().err


def test_render_benchmark_is_registered():
    assert BENCHMARKS["render"][0] == "benchmarks.render_speed"
