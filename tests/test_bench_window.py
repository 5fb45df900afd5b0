"""Smoke run of ``vpigeon bench --target window`` under Xvfb (no speed asserted): both variants
ran on the window target, with the fraction of driver flip times and the measured refresh."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import run_xvfb
from helpers.display import ROOT, display_env


def test_bench_window_target_ours_and_serial(tmp_path):
    out = tmp_path / "bench.json"
    with run_xvfb("160x120x24") as display:
        proc = subprocess.run([sys.executable, "-m", "vpigeon.cli", "bench", "--target", "window",
                               "--seconds", "1", "--resolution", "160x120", "--json", str(out)],
                              env=display_env(display), cwd=ROOT, capture_output=True, text=True,
                              timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["spec"]["target"] == "window" and res["spec"]["x_display"] == display
    for name in ("ours", "serial"):
        v = res["variants"][name]
        src = v["present_source"]
        assert src["driver"] + src["host"] == v["presented"] > 0
        assert src["driver_fraction"] == 0.0  # llvmpipe + Xvfb: no GLX_OML_sync_control
        assert v["totals"]["target"] == "window"
        assert v["totals"]["display_timing"]["paced"] is False  # Xvfb: the swap is not paced
        assert v["totals"]["render"]["size_px"] == [160, 120]
    assert "presented_ns from driver flip times: 0 of" in proc.stdout
