"""Driver flip times: what llvmpipe + Xvfb offers, and the UST/MSC path on a fake vblank source
(a subclass of the real OmlFlips) under the real window daemon: present_source, phase lock, and
missed vblanks (MSC jumps) dropped as MISSED_VBLANK, for the pipelined and the serial loop."""

from __future__ import annotations

import pytest

from conftest import run_xvfb
from helpers.display import run_isolated
from helpers.daemon import write_config

FAKE_OML = """
    import time
    from controller.render.flip import OmlFlips

    class FakeOml(OmlFlips):
        '''Vblanks every 1/RATE s of CLOCK_MONOTONIC; from call SKIP_FROM on, every SKIP_EVERY-th
        swap flips one vblank late (as a driver does when the frame came too late).'''

        def __init__(self, rate_hz, skip_from=10**9, skip_every=10**9):
            self.period = 1e9 / rate_hz
            self.base = time.monotonic_ns()
            self.calls, self.skip_from, self.skip_every = 0, skip_from, skip_every
            self.late = 0

        def _msc_after(self, t_ns):
            return int((t_ns - self.base) // self.period) + 1

        def sync_values(self):
            msc = self._msc_after(time.monotonic_ns()) - 1
            return int(self.base + msc * self.period), msc

        def wait_for_swap(self):
            self.calls += 1
            msc = self._msc_after(time.monotonic_ns())
            if self.calls >= self.skip_from and (self.calls - self.skip_from) % self.skip_every == 0:
                msc += 1
                self.late += 1
            ust = int(self.base + msc * self.period)
            while time.monotonic_ns() < ust:
                time.sleep(max(0.0, (ust - time.monotonic_ns()) / 1e9 - 0.0002))
            return ust, msc
"""


@pytest.fixture(scope="module")
def xvfb():
    with run_xvfb("160x120x24") as display:
        yield display


def test_llvmpipe_under_xvfb_has_no_server_oml_so_frames_are_host_timed(xvfb):
    out = run_isolated(xvfb, """
        import glfw, json
        from controller.render.flip import glx_extensions
        from controller.render.window import WindowTarget
        target = WindowTarget(0)
        exts = glx_extensions(glfw.get_x11_display(), target.monitor.screen)
        target.draw_blank(True)
        stamp = target.present()
        print(json.dumps({"oml": "GLX_OML_sync_control" in exts, "flips": target.flips is not None,
                          "source": int(target.present_source), "msc": target.present_msc,
                          "stamp": stamp, "timing": target.measure_swaps(0.2).as_dict()}))
    """)
    assert out["flips"] == out["oml"]  # used exactly when client and server offer it
    if not out["oml"]:  # Mesa llvmpipe + Xvfb (this machine, CI): post-swap host times
        assert out["source"] == 1 and out["msc"] == -1 and out["stamp"] > 0
    assert out["timing"]["source"] == ("driver" if out["oml"] else "host")


def test_fake_driver_flips_give_driver_times_and_a_measured_rate(xvfb):
    out = run_isolated(xvfb, FAKE_OML + """
    import json
    from controller.render.window import WindowTarget
    target = WindowTarget(0, refresh_hz=100.0)
    target.flips = FakeOml(100.0)
    timing = target.session_timing()
    target.start_ring(2)
    import numpy as np
    from controller.render.poses import standing_pose
    target.render_slot(0, *standing_pose(), False)
    target.slot_ready(0, 2_000_000_000)
    stamp = target.present_slot(0, True)
    print(json.dumps({"timing": timing.as_dict(), "source": int(target.present_source),
                      "stamp_on_grid": (stamp - target.flips.base) / target.flips.period,
                      "msc": target.present_msc, "facts": target.describe()["timing"]["source"]}))
    """)
    t = out["timing"]
    assert t["source"] == "driver" and t["paced"] and t["rate"] == "100/1"
    assert out["source"] == 2 and out["msc"] > 0 and out["facts"] == "driver"
    assert abs(out["stamp_on_grid"] - round(out["stamp_on_grid"])) < 1e-6


DAEMON = FAKE_OML + """
    import json, sys
    from controller import config
    from controller.daemon import Daemon
    from controller.render.flip import OmlFlips
    from controller.session_read import read_frames, read_meta
    fakes = []
    def fake_open(cls, dpy, drawable, screen):
        fakes.append(FakeOml(120.0, skip_from=150, skip_every=30))
        return fakes[-1]
    OmlFlips.open = classmethod(fake_open)
    cfg = config.load(sys.argv[1])
    code = Daemon(cfg, seconds=2.0, environ={}).run()
    (path,) = sorted(cfg.session.log_dir.glob("*.sqlite"))
    f, meta = read_frames(path), read_meta(path)
    print(json.dumps({"code": code, "late_flips": fakes[0].late,
                      "base": fakes[0].base, "period": fakes[0].period,
                      **{k: f[k].tolist() for k in ("drop_reason", "present_source", "presented_ns",
                                                    "scheduled_ns", "dropped")},
                      "timing": meta["display_timing"], "t0": meta["t0_ns"]}))
"""


@pytest.mark.parametrize("render_ahead", [2, 0])
def test_window_daemon_on_driver_flips_drops_the_slots_a_late_flip_took(tmp_path, rig_bundle, xvfb,
                                                                          render_ahead):
    cfg = write_config(tmp_path, rig_bundle, extra=f"[loop]\nrender_ahead = {render_ahead}\n")
    cfg.write_text(cfg.read_text().replace(
        "[display]\nwidth_px = 96\nheight_px = 64\n",
        '[display]\ntarget = "window"\nwidth_px = 160\nheight_px = 120\n'))
    import subprocess, sys, textwrap, json
    from helpers.display import ROOT, display_env
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(DAEMON), str(cfg)],
                          env=display_env(xvfb), capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["code"] == 0 and out["timing"]["source"] == "driver" and out["timing"]["rate"] == "120/1"
    base, period = out["base"], out["period"]
    grid = (out["t0"] - base) / period
    assert abs(grid - round(grid)) < 1e-3  # slot 0 is on a (fake) vblank
    shown = [i for i, d in enumerate(out["dropped"]) if not d]
    assert shown and all(out["present_source"][i] == 2 for i in shown)  # every frame: driver time
    assert all(out["present_source"][i] == 0 for i, d in enumerate(out["dropped"]) if d)
    assert out["late_flips"] >= 1
    taken = [i for i, r in enumerate(out["drop_reason"]) if r == 4]  # MISSED_VBLANK
    assert taken, out["drop_reason"]
    for i in taken:  # the frame before it (or before its run of drops) flipped late
        j = i - 1
        while out["dropped"][j]:
            j -= 1
        assert out["presented_ns"][j] - out["scheduled_ns"][j] >= 0.9 * period


def test_an_unplugged_monitor_makes_the_next_present_fail_with_the_reason(xvfb):
    out = run_isolated(xvfb, """
        import json
        from controller.render.window import WindowTarget
        from vpigeon.errors import RenderError
        target = WindowTarget(0)
        glfw = target._glfw
        on_monitor = target._callbacks[2]
        on_monitor(glfw.get_monitors()[0], glfw.CONNECTED)  # a monitor plugged in: nothing happens
        target.draw_blank(False)
        target.present()
        on_monitor(target._handle, glfw.DISCONNECTED)  # what glfw reports when the output goes away
        try:
            target.present()
            error = None
        except RenderError as exc:
            error = str(exc)
        target.close()
        print(json.dumps({"error": error}))
    """)
    assert out["error"] == "display lost: monitor :{}.0/screen was disconnected".format(xvfb[1:])
