"""Shared pytest fixtures and the component-requirement rule.

Rule: a test that needs a system component (Mesa EGL, avr-gcc, simavr,
systemd-analyze, ...) calls :func:`require`. Outside CI a missing component
skips the test with a message saying what to install; in CI (``CI=true``) it
fails, because ``.ci/run`` is supposed to have installed it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from hypothesis import settings
from tqdm import tqdm

# tqdm's monitor thread (started by progress bars in the training tests) wakes every
# 10 s and allocates; the tracemalloc-based no-allocation tests see every thread, and a
# full-suite run once caught a 2.1 kB transient from it. Tests never need the monitor.
tqdm.monitor_interval = 0

# No Hypothesis deadline anywhere: a deadline is a timing assertion, and on a loaded 2-core
# machine single examples of the slower properties took over the default 200 ms. Examples
# are still derandomised per test only where a test asks for it.
settings.register_profile("vpigeon", deadline=None)
settings.load_profile("vpigeon")

DATA_DIR = Path(__file__).parent / "data"
SAMPLE_BVH = DATA_DIR / "blender-rig-walk-24fps.bvh"
SAMPLE_BVH_SEGMENTS = "body=pelvis,head=face,left_foot=foot.L,right_foot=foot.R"


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "timing_sensitive: runs in real time (threads, processes, the simulator); "
        ".ci/run runs these a second time under two CPU burners")


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def require(component: str, available: bool, install: str) -> None:
    """Skip (locally) or fail (in CI) when ``component`` is not available."""
    if available:
        return
    message = f"needs {component}; install it with: {install}"
    if in_ci():
        pytest.fail(f"CI: {message}", pytrace=False)
    pytest.skip(message)


def require_program(program: str, install: str) -> str:
    """Return the path of ``program`` or skip/fail per :func:`require`."""
    path = shutil.which(program)
    require(program, path is not None, install)
    return path  # type: ignore[return-value]


def require_fifo() -> None:
    """Skip (locally) or fail (in CI) unless this process may use SCHED_FIFO."""
    from benchmarks.load import fifo_permitted

    require("SCHED_FIFO (root, CAP_SYS_NICE or an rtprio limit)", fifo_permitted(1) is True,
            "run as root, or allow it: `ulimit -r 99` / LimitRTPRIO=99 in the unit")


def require_egl() -> None:
    """Skip (locally) or fail (in CI) unless a headless EGL OpenGL context can be made."""
    from controller.render.headless import egl_available

    require("Mesa EGL (headless OpenGL 3.3)", egl_available(),
            "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri")


class XvfbServer:
    """A running Xvfb: ``display`` (":N"), ``proc`` (kill it to take the display away)."""

    def __init__(self, display: str, proc: subprocess.Popen):
        self.display, self.proc = display, proc


@contextlib.contextmanager
def start_xvfb(*screens: str):
    """Start Xvfb with one X screen per ``screens`` entry ("WxHxD"; skip locally / fail in CI when
    missing) and yield an :class:`XvfbServer`."""
    xvfb = require_program("Xvfb", "apt-get install -y xvfb")
    # -noreset: by default Xvfb regenerates when its last client disconnects, and a client that
    # connects meanwhile (the next test's subprocess) sees its connection reset
    args = [xvfb, "-displayfd", "1", "-nolisten", "tcp", "-noreset"]
    for i, screen in enumerate(screens or ("640x480x24",)):
        args += ["-screen", str(i), screen]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    number = proc.stdout.readline().decode().strip()
    if not number:
        proc.kill()
        pytest.fail("Xvfb did not report its display number")
    try:
        yield XvfbServer(f":{number}", proc)
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(timeout=10)


@contextlib.contextmanager
def run_xvfb(screen: str = "640x480x24", *more_screens: str):
    """Start Xvfb (skip locally / fail in CI when missing) and yield its ``DISPLAY`` (":N")."""
    with start_xvfb(screen, *more_screens) as server:
        yield server.display


@pytest.fixture
def sample_bvh() -> Path:
    return SAMPLE_BVH


@pytest.fixture(scope="session")
def rig_bundle(tmp_path_factory) -> Path:
    """A small 2-layer CRBM (16/20 hidden) exported by the real exporter, for the RuntimeModel.

    Small so that the timing-sensitive daemon tests hold on a loaded 2-core CI
    machine; the bundled paper-size default is tested in test_daemon_default_bundle.py.
    """
    from model_export.export import export_model
    from helpers.models import random_model
    out = tmp_path_factory.mktemp("bundle") / "b"
    export_model(random_model(seed=5, scale1=0.05), out, weights="float32")
    return out
