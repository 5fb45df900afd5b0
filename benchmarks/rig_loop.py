"""Run the real rig loop for a benchmark: daemon parts, session log on, probes attached.

:func:`run_rig` opens the parts the way ``vpigeon run`` does
(:func:`controller.parts.open_model`, ``open_target``, ``open_device``,
:class:`controller.session_factory.SessionFactory`, :class:`controller.loop.RigLoop`),
starts one session for the configured duration and runs the loop in the
calling thread until the session ends. The per-slot timestamps are read back
from the session log; the probes (:mod:`benchmarks.probes`) add the model
step, log enqueue and loop-thread CPU time per slot.
"""

from __future__ import annotations

import dataclasses
import os
import sqlite3
import time
from pathlib import Path

import numpy as np

from benchmarks.probes import MemorySampler, TimedModel, TimedRing, peak_rss_bytes
from controller import config as rig_config
from controller.clock import MonotonicClock
from controller.parts import open_device, open_model, open_target
from controller.session_factory import SessionFactory
from controller.loop import RigLoop
from controller.realtime import enter_realtime, leave_realtime
from controller.session_read import read_frames


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """What one benchmark run does.

    Attributes
    ----------
    seconds : float
        Session length (s).
    size_px : (int, int)
        Render resolution (width, height).
    mode : str
        ``"generate"`` or ``"playback"`` (playback + fill-in of the missing dims).
    trial : Path or None
        Playback trial (.npz container).
    sync_url : str
        Sync device URL.
    fifo_priority : int
        SCHED_FIFO priority of the loop thread (0 = ordinary scheduling).
    rate_hz : float
    samples : int
        MSAA samples of the render target.
    trace_memory : bool
        Also trace allocations with ``tracemalloc`` (slower; growth after warm-up by line).
    """

    seconds: float
    size_px: tuple[int, int]
    mode: str
    trial: Path | None
    sync_url: str
    fifo_priority: int = 0
    rate_hz: float = 120.0
    samples: int = 0
    trace_memory: bool = False


def rig_table(spec: RunSpec, work_dir: Path) -> dict:
    """The rig configuration (a parsed-TOML table) of a benchmark run."""
    return {
        "display": {"refresh_hz": spec.rate_hz, "width_px": spec.size_px[0],
                    "height_px": spec.size_px[1], "target": "headless"},
        "render": {"samples": spec.samples},
        "sync": {"url": spec.sync_url, "display_latency_ms": 4.0},
        "session": {"log_dir": str(work_dir / "sessions"), "mode": spec.mode,
                    "trial": str(spec.trial) if spec.trial else ""},
        "realtime": {"fifo_priority": spec.fifo_priority},
        "control": {"socket": str(work_dir / "bench.sock")},
    }


class _ProbedFactory:
    """The daemon's session factory, with the session's ring swapped for a :class:`TimedRing`."""

    def __init__(self, factory: SessionFactory, model: TimedModel, n_slots: int):
        self.factory, self.model, self.n_slots = factory, model, n_slots
        self.ring: TimedRing | None = None
        self.log_path: Path | None = None

    def __call__(self, args: dict, now_ns: int):
        run = self.factory(args, now_ns)
        self.ring = TimedRing.replacing(run.ring, self.n_slots, self.model)
        run.ring = run.log.ring = self.ring  # nothing has been committed yet
        self.log_path = Path(run.log.path)
        return run


def run_rig(spec: RunSpec, work_dir: Path, warmup_s: float) -> dict:
    """Run one session of the real loop; returns per-slot arrays and run totals (see :func:`collect`)."""
    work_dir.mkdir(parents=True, exist_ok=True)
    cfg = rig_config.from_dict(rig_table(spec, work_dir), base_dir=work_dir, source="<bench>")
    clock = MonotonicClock(cfg.loop.spin_us * 1000)
    n_slots = int(round(spec.seconds * spec.rate_hz))
    model = TimedModel(open_model(cfg))
    parts = [open_target(cfg, clock)]
    try:
        parts.append(open_device(cfg))
        target, device = parts
        factory = _ProbedFactory(SessionFactory(cfg, model, device), model, n_slots)
        loop = RigLoop(clock, target, device, factory, factory.factory.resolve_mode)
        loop.submit("start", {"mode": spec.mode, "seed": 7, "seconds": spec.seconds,
                              "trial": str(spec.trial) if spec.trial else None})
        sampler = MemorySampler(int(spec.seconds * 2) + 64,
                                trace_after_s=warmup_s if spec.trace_memory else None).start()
        rt = enter_realtime(spec.fifo_priority, freeze_gc=True)
        cpu0, wall0 = os.times(), time.monotonic_ns()
        try:
            loop.run()
        finally:
            cpu1, wall1 = os.times(), time.monotonic_ns()
            leave_realtime(rt)
        rss_t, rss = sampler.stop()
        traced = sampler.traced_growth()
        gl = _gl_info(target)
    finally:
        for part in reversed(parts):
            part.close()
    totals = {"process_cpu_s": (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system),
              "wall_s": (wall1 - wall0) / 1e9, "peak_rss_bytes": peak_rss_bytes(),
              "realtime": rt.as_dict(), "loop_dropped": loop.last_session.get("dropped"),
              "session_log": str(factory.log_path), "render": gl, "tracemalloc": traced}
    return collect(factory.log_path, factory.ring, rss_t, rss, totals, warmup_s, n_slots)


def _gl_info(target) -> dict:
    info = getattr(getattr(target, "ctx", None), "info", {}) or {}
    return {"renderer": info.get("GL_RENDERER", "?"), "version": info.get("GL_VERSION", "?"),
            "size_px": list(target.size_px), "samples": getattr(target, "samples", None)}


def collect(log_path: Path, ring: TimedRing, rss_t: np.ndarray, rss: np.ndarray, totals: dict,
            warmup_s: float, n_slots: int) -> dict:
    """Per-slot arrays of a finished session, from its log and the probes.

    Returns
    -------
    dict
        ``scheduled_ns, started_ns, presented_ns (n,) int64``, ``dropped (n,) bool``,
        ``stages``: ``{model, post_process, render, present, sync_enqueue, log_enqueue}``
        each ``(n,) int64`` ns, ``work_ns (n,)`` (started -> record committed),
        ``cpu_ns (n,)`` loop-thread CPU per slot, ``rss_t_ns``/``rss_bytes`` samples,
        ``warmup_s`` and ``totals``.
    """
    f = read_frames(log_path)
    n = len(f["frame_id"])
    model_ns, log_ns, cpu_ns = ring.model_ns[:n], ring.log_ns[:n], ring.cpu_ns[:n]
    pose = f["pose_ready_ns"] - f["started_ns"]
    stages = {"model": model_ns, "post_process": pose - model_ns,
              "render": f["render_done_ns"] - f["pose_ready_ns"],
              "present": f["presented_ns"] - f["render_done_ns"],
              "sync_enqueue": f["pulse_ns"] - f["presented_ns"], "log_enqueue": log_ns}
    with sqlite3.connect(str(log_path)) as db:
        logged = db.execute("SELECT count(*) FROM frames").fetchone()[0]
    totals = {**totals, "frames_logged": int(logged), "frames_planned": int(n_slots)}
    return {"scheduled_ns": f["scheduled_ns"], "started_ns": f["started_ns"],
            "presented_ns": f["presented_ns"], "dropped": f["dropped"].astype(bool),
            "stages": stages, "work_ns": f["pulse_ns"] - f["started_ns"] + log_ns, "cpu_ns": cpu_ns,
            "rss_t_ns": rss_t, "rss_bytes": rss, "warmup_s": float(warmup_s), "totals": totals}
