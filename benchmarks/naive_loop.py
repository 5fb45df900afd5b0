"""The naive way to write the stimulus loop, measured in the same format as the rig loop.

Per frame, in one thread, every call synchronous:

1. model: the numpy reference step (``model_export.inference.generate_step_2layer``
   in generate mode, ``model_export.fillin.fill_in_free_energy_frame`` on the
   trial's frame in playback mode), float64, on random paper-size parameters
   (2 layers, 600/600 hidden, order 12; the time does not depend on the values);
2. post-process: un-normalise, :class:`controller.kinematics.BodyIntegrator`;
3. render: full-frame draw (clear + bird + patch) and ``glFinish``;
4. readback: the whole frame read back to host memory;
5. sync: the PULSE message written synchronously to the device transport
   (the same kind of device as the rig run: ``sim://`` or the firmware on a pty);
6. log: one SQLite ``INSERT`` and ``COMMIT`` per frame (default journal and sync settings);
7. ``time.sleep(1 / rate)``, relative: the period is work + sleep, so the
   loop drifts off the display's grid.

Lateness is the wake time minus the ideal deadline ``t0 + k T``.
"""

from __future__ import annotations

import os
import sqlite3
import time
from pathlib import Path

import numpy as np

from benchmarks.probes import MemorySampler, peak_rss_bytes
from controller.kinematics import BodyIntegrator, StartPose
from controller.render.headless import HeadlessTarget
from controller.render.scene import RenderSettings

_STAGES = ("model", "post_process", "render", "present", "sync_enqueue", "log_enqueue")


def _model_step(mode: str, trial):
    """A closure ``step() -> (24,) float64`` normalised frame, with its own history update."""
    from benchmarks.model_step import random_paper_model
    from model_export.fillin import fill_in_free_energy_frame
    from model_export.inference import generate_step_2layer

    model = random_paper_model()
    rng = np.random.default_rng(1)
    v_past = np.asarray(model.seed_history[-12:][::-1], np.float64).copy()
    h1_past = rng.random((model.layer2.order, model.layer1.n_hidden))
    K, H2 = 30, model.layer2.n_hidden
    state = {"i": 0}

    def step():
        if mode == "playback":
            i = state["i"] % len(trial.frames)
            state["i"] += 1
            partial = (trial.frames[i] - model.norm_mean) / model.norm_std
            known = trial.known[i]
            v = partial if known.all() else fill_in_free_energy_frame(model.layer1, v_past, partial, known)
        else:
            v, h1 = generate_step_2layer(model, v_past, h1_past, rng.random((K, H2)))
            h1_past[1:] = h1_past[:-1].copy()
            h1_past[0] = h1
        v_past[1:] = v_past[:-1].copy()
        v_past[0] = v
        return v * model.norm_std + model.norm_mean
    return step


def _open_log(path: Path) -> sqlite3.Connection:
    db = sqlite3.connect(str(path))
    db.execute("CREATE TABLE frames (frame_id INTEGER PRIMARY KEY, started_ns INTEGER, "
               "presented_ns INTEGER, pose BLOB)")
    return db


def run_naive(seconds: float, size_px: tuple[int, int], mode: str, trial, sync_url: str,
              work_dir: Path, rate_hz: float = 120.0, samples: int = 0, warmup_s: float = 5.0) -> dict:
    """Run the naive loop for ``seconds`` of wall time (at most ``seconds * rate_hz`` frames).

    Returns the same dict as :func:`benchmarks.rig_loop.collect`.
    """
    from firmware_bridge import messages as m
    from firmware_bridge.transports import open_transport

    work_dir.mkdir(parents=True, exist_ok=True)
    n = int(round(seconds * rate_hz))
    step = _model_step(mode, trial)
    integ = BodyIntegrator(StartPose(np.zeros(2), 0.0))
    pos, rot = np.zeros((4, 3)), np.zeros((4, 3, 3))
    target = HeadlessTarget(size_px, RenderSettings(samples=samples))
    transport = open_transport(sync_url)
    transport.open()
    db = _open_log(work_dir / f"naive-{time.monotonic_ns()}.sqlite")
    t = {name: np.zeros(n, np.int64) for name in ("started", "presented", "cpu", *_STAGES)}
    period_ns = int(round(1e9 / rate_hz))
    sampler = MemorySampler(int(seconds * 2) + 64).start()
    cpu0 = os.times()
    t0 = time.monotonic_ns()
    end_ns = t0 + int(seconds * 1e9)
    k = 0
    try:
        while k < n and time.monotonic_ns() < end_ns:  # the naive loop drifts: stop on wall time
            _naive_frame(k, t, step, integ, pos, rot, target, transport, db, m)
            time.sleep(1.0 / rate_hz)
            transport.read(0.0)  # discard what the device sent (outside the timed stages)
            k += 1
        cpu_end_ns, wall_end_ns = time.thread_time_ns(), time.monotonic_ns()
    finally:
        cpu1 = os.times()
        rss_t, rss = sampler.stop()
        db.close()
        transport.close()
        target.close()
    totals = {"process_cpu_s": (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system),
              "wall_s": (wall_end_ns - t0) / 1e9, "peak_rss_bytes": peak_rss_bytes(), "frames_planned": n}
    t = {name: a[:k] for name, a in t.items()}
    t["cpu"] = np.diff(t["cpu"], append=cpu_end_ns)  # thread CPU from frame start to the next
    return _as_run(t, t0 + np.arange(k, dtype=np.int64) * period_ns, rss_t, rss, totals, warmup_s)


def _as_run(t: dict, scheduled_ns: np.ndarray, rss_t, rss, totals: dict, warmup_s: float) -> dict:
    """The naive loop's arrays ``t`` (each (k,)) in the format of :func:`benchmarks.rig_loop.collect`."""
    return {"scheduled_ns": scheduled_ns, "started_ns": t["started"], "presented_ns": t["presented"],
            "dropped": np.zeros(len(scheduled_ns), bool), "stages": {s: t[s] for s in _STAGES},
            "work_ns": sum(t[s] for s in _STAGES), "cpu_ns": t["cpu"], "rss_t_ns": rss_t,
            "rss_bytes": rss, "warmup_s": float(warmup_s), "totals": totals}


def _naive_frame(k, t, step, integ, pos, rot, target, transport, db, m) -> None:
    """One naive frame; stage durations (ns) go into ``t[stage][k]``."""
    clock = time.monotonic_ns
    c0 = time.thread_time_ns()
    a = clock()
    frame = step()
    b = clock()
    integ.step(frame, pos, rot)
    c = clock()
    target.draw(pos.astype(np.float32), rot.astype(np.float32), bool(k & 1))
    target.ctx.finish()
    d = clock()
    target.read_pixels()
    e = clock()
    transport.write(m.encode(m.Pulse(k & 0xFFFFFFFF, 0), k & 0xFF))
    f = clock()
    db.execute("INSERT INTO frames VALUES (?, ?, ?, ?)", (k, a, e, frame.astype(np.float32).tobytes()))
    db.commit()
    g = clock()
    t["started"][k], t["presented"][k], t["cpu"][k] = a, e, c0
    for name, lo, hi in (("model", a, b), ("post_process", b, c), ("render", c, d),
                         ("present", d, e), ("sync_enqueue", e, f), ("log_enqueue", f, g)):
        t[name][k] = hi - lo
