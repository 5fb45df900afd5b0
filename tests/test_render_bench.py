"""The render benchmark runs and reports its numbers (no speed asserts: speed lives in benchmarks/)."""

from __future__ import annotations

import json

from benchmarks import render_speed
from controller.render.headless import egl_available
from conftest import require


def test_render_benchmark_reports_draw_finish_and_readback(tmp_path, capsys):
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(),
            "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri")
    out = tmp_path / "bench.json"
    assert render_speed.main(["render_speed", "--frames", "3", "--resolutions", "64x48",
                              "--samples", "0,4", "--json", str(out)]) == 0
    results = json.loads(out.read_text())
    assert [r["samples"] for r in results][0] == 0 and len(results) == 2
    for r in results:
        assert r["size_px"] == [64, 48] and r["frames"] == 3
        for key in ("draw_ms", "draw_finish_ms", "readback_ms"):
            assert r[key]["median"] > 0 and r[key]["max"] >= r[key]["median"]
        assert r["draw_finish_ms"]["median"] >= r["draw_ms"]["median"]
    assert "64x48" in capsys.readouterr().out
