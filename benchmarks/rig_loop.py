"""Run the real rig loop for a benchmark: the daemon's parts and layout, session log on, probes attached.

:func:`run_rig` opens the rig with :func:`controller.daemon.open_rig` (the
same parts, in the same order, as ``vpigeon run``), applies the same real-time
layout (:func:`controller.realtime.enter_realtime`), starts one session for
the configured duration and runs the loop in the calling thread until it
ends. Every per-slot timestamp is read back from the session log (scheduled,
woke, pose ready, render submitted / seen finished, presented, pulse sent,
the device's pulse edge mapped to host time); the probes add the model step
(serial loop only: the pipelined loop's model runs in the content process),
the record-fill time and the loop thread's CPU time per slot, and the RSS of
this process plus the content process.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from benchmarks.probes import MemorySampler, TimedModel, TimedRing, peak_rss_bytes
from controller import config as rig_config
from controller.daemon import open_rig
from controller.realtime import enter_realtime, leave_realtime, read_proc_stat
from controller.session_read import read_frames, read_meta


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
        SCHED_FIFO priority of the loop thread, the other roles below it (0 = ordinary scheduling).
    render_ahead : int
        ``loop.render_ahead``: 0 is the serial loop, K >= 1 the pipeline, -1 the target's default.
    rate_hz : float
    samples : int
        MSAA samples of the render target.
    trace_memory : bool
        Also trace allocations with ``tracemalloc`` (slower; growth after warm-up by line).
    content : str
        ``loop.content`` (``"process"`` or ``"inline"``) for K >= 1.
    target : str
        ``display.target``: ``"headless"`` (EGL offscreen) or ``"window"`` (the window target,
        fullscreen on monitor 0 of ``$DISPLAY``; its mode is used even if it is not ``size_px``;
        a refresh that is not paced by a vblank, as under Xvfb, is allowed and logged).
    tracking_url : str
        ``tracking.url`` (closed-loop benchmark; "" = none).
    content_lead_us : int
        ``tracking.content_lead_us``.
    kernel_workers_priority : int
        ``realtime.kernel_workers_priority`` (0 = the kernel's workers left alone).
    """

    seconds: float
    size_px: tuple[int, int]
    mode: str
    trial: Path | None
    sync_url: str
    fifo_priority: int = 0
    render_ahead: int = -1
    rate_hz: float = 120.0
    samples: int = 0
    trace_memory: bool = False
    content: str = "process"
    target: str = "headless"
    tracking_url: str = ""
    content_lead_us: int = 6000
    kernel_workers_priority: int = 0


def rig_table(spec: RunSpec, work_dir: Path) -> dict:
    """The rig configuration (a parsed-TOML table) of a benchmark run."""
    display = {"refresh_hz": spec.rate_hz, "width_px": spec.size_px[0], "height_px": spec.size_px[1],
               "target": spec.target}
    if spec.target == "window":
        display.update(monitor="0", fullscreen=True, mode_mismatch="warn", allow_refresh_mismatch=True)
    return {
        "display": display,
        "render": {"samples": spec.samples},
        "sync": {"url": spec.sync_url, "display_latency_ms": 4.0},
        "session": {"log_dir": str(work_dir / "sessions"), "mode": spec.mode,
                    "trial": str(spec.trial) if spec.trial else ""},
        "loop": {"render_ahead": spec.render_ahead, "content": spec.content},
        "realtime": {"fifo_priority": spec.fifo_priority,
                     "kernel_workers_priority": spec.kernel_workers_priority},
        "control": {"socket": str(work_dir / "bench.sock")},
        **({"tracking": {"url": spec.tracking_url, "allow_uncalibrated": True, "behaviour": "orient",
                         "content_lead_us": spec.content_lead_us}} if spec.tracking_url else {}),
    }


class _ProbedFactory:
    """The daemon's session factory, with the session's ring swapped for a :class:`TimedRing`."""

    def __init__(self, factory, model, n_slots: int):
        self.factory, self.model, self.n_slots = factory, model, n_slots
        self.ring: TimedRing | None = None
        self.log_path: Path | None = None

    def __call__(self, args: dict, now_ns: int):
        run = self.factory(args, now_ns)
        self.ring = TimedRing.replacing(run.ring, self.n_slots, self.model)
        run.ring = run.log.ring = self.ring  # nothing has been committed yet
        self.log_path = Path(run.log.path)
        return run


class _NoModel:
    """Probe stand-in when the model runs in the content process (no model time in this process)."""

    @staticmethod
    def take_ns() -> int:
        return 0


def run_rig(spec: RunSpec, work_dir: Path, warmup_s: float) -> dict:
    """Run one session of the real loop; returns per-slot arrays and run totals (see :func:`collect`)."""
    work_dir.mkdir(parents=True, exist_ok=True)
    cfg = rig_config.from_dict(rig_table(spec, work_dir), base_dir=work_dir, source="<bench>")
    n_slots = int(round(spec.seconds * spec.rate_hz))
    parts: list = []
    try:
        rig = open_rig(cfg, parts=parts, wrap_model=TimedModel)
        probe_model = rig.model if isinstance(rig.model, TimedModel) else _NoModel()
        factory = _ProbedFactory(rig.factory, probe_model, n_slots)
        rig.loop.open_session = factory
        tracker = rig.factory.tracker
        rig.loop.submit("start", {"mode": spec.mode, "seed": 7, "seconds": spec.seconds,
                                  "trial": str(spec.trial) if spec.trial else None})
        child = getattr(getattr(rig.content, "proc", None), "pid", None)
        sampler = MemorySampler(int(spec.seconds * 2) + 64, pids=[child] if child else [],
                                trace_after_s=warmup_s if spec.trace_memory else None).start()
        r = cfg.realtime
        rt = enter_realtime(r.fifo_priority, r.cpu, r.mlockall, r.gc_freeze, r.switch_interval_us,
                            r.kernel_workers_priority)
        cpu0, wall0, child_cpu0 = os.times(), time.monotonic_ns(), _child_cpu_s(child)
        try:
            rig.loop.run()
        finally:
            cpu1, wall1, child_cpu1 = os.times(), time.monotonic_ns(), _child_cpu_s(child)
            leave_realtime(rt)
        rss_t, rss = sampler.stop()
        traced = sampler.traced_growth()
        tracker_counters = tracker.counters() if tracker is not None else {}
        gl = _gl_info(rig.target)
    finally:
        for part in reversed(parts):
            part.close()
    totals = {"process_cpu_s": (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system),
              "content_process_cpu_s": child_cpu1 - child_cpu0, "wall_s": (wall1 - wall0) / 1e9,
              "peak_rss_bytes": peak_rss_bytes(), "realtime": rt.as_dict(),
              "render_ahead": cfg.loop.render_ahead, "loop_dropped": rig.loop.last_session.get("dropped"),
              "session_log": str(factory.log_path), "render": gl, "tracemalloc": traced,
              "target": spec.target, "display_timing": read_meta(factory.log_path).get("display_timing"),
              "tracker": tracker_counters}
    return collect(factory.log_path, factory.ring, rss_t, rss, totals, warmup_s, n_slots)


def _child_cpu_s(pid: int | None) -> float:
    """User + system CPU seconds of process ``pid`` so far (0 without one)."""
    if not pid:
        return 0.0
    try:
        _, fields = read_proc_stat(f"/proc/{pid}/stat")
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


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
        ``scheduled_ns, started_ns, presented_ns, pulse_ns, edge_ns (n,) int64`` (``edge_ns``:
        the device's pulse edge on the host clock, -1 where unknown), ``dropped (n,) bool``,
        ``drop_reason (n,)``, ``present_source (n,)`` (:class:`controller.records.PresentSource`),
        ``stages``: name -> ``(n,) int64`` ns, ``cpu_ns (n,)`` loop-thread
        CPU per slot, ``rss_t_ns``/``rss_bytes`` samples, ``warmup_s`` and ``totals``;
        ``track``: the closed-loop columns per frame (:func:`benchmarks.tracking.track_arrays`).
    """
    f = read_frames(log_path)
    n = len(f["frame_id"])
    model_ns, log_ns, cpu_ns = ring.model_ns[:n], ring.log_ns[:n], ring.cpu_ns[:n]
    if totals["render_ahead"] == 0:  # serial: every stage inside the slot, after the wake-up
        pose = f["pose_ready_ns"] - f["started_ns"]
        stages = {"model": model_ns, "post_process": pose - model_ns,
                  "render": f["render_done_ns"] - f["pose_ready_ns"],
                  "present": f["presented_ns"] - f["render_done_ns"]}
    else:  # pipelined: content and frame prepared ahead; the slot itself only presents
        stages = {"content_lead": f["scheduled_ns"] - f["pose_ready_ns"],
                  "render": f["render_done_ns"] - f["render_start_ns"],
                  "render_lead": f["scheduled_ns"] - f["render_done_ns"],
                  "present": f["presented_ns"] - f["started_ns"]}
    stages.update(pulse=f["pulse_ns"] - f["presented_ns"], log_enqueue=log_ns)
    totals = {**totals, "frames_logged": int(n), "frames_planned": int(n_slots)}
    from benchmarks.tracking import track_arrays
    return {"track": track_arrays(log_path, f), "scheduled_ns": f["scheduled_ns"], "started_ns": f["started_ns"],
            "presented_ns": f["presented_ns"], "pulse_ns": f["pulse_ns"],
            "edge_ns": f["device_pulse_host_ns"], "dropped": f["dropped"].astype(bool),
            "drop_reason": f["drop_reason"], "present_source": f["present_source"],
            "stages": stages, "cpu_ns": cpu_ns,
            "rss_t_ns": rss_t, "rss_bytes": rss, "warmup_s": float(warmup_s), "totals": totals}
