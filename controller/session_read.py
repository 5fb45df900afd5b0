"""Reading a session log back: frames as arrays, metadata, events, and the summary.

Every reader opens the file read-only (:func:`controller.session_log.connect`
with ``read_only=True``): reading a session, even one whose writer was
killed, changes nothing on disk.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from controller.records import TRACK_FLOAT_COLUMNS, TRACK_INT_COLUMNS, TrackState
from controller.session_log import FRAME_COLUMNS, POSE_COLUMNS, TRACKING_COLUMNS, connect
from firmware_bridge.pulses import ON_THE_WIRE

_POSE_SHAPES = {"pose": (24,), "world_pos_mm": (4, 3), "world_rot": (4, 3, 3)}


def read_meta(path) -> dict:
    db = connect(path, read_only=True)
    try:
        return {k: json.loads(v) for k, v in db.execute("SELECT key, value FROM meta")}
    finally:
        db.close()


def read_events(path) -> list[dict]:
    db = connect(path, read_only=True)
    try:
        rows = db.execute("SELECT id, host_ns, frame_id, kind, detail FROM events ORDER BY id").fetchall()
    finally:
        db.close()
    return [{"id": i, "host_ns": t, "frame_id": f, "kind": k, "detail": json.loads(d or "{}")}
            for i, t, f, k, d in rows]


def read_frames(path) -> dict[str, np.ndarray]:
    """Every frame row as arrays, by column (missing sync values are -1).

    Columns a session file predates (written by an older vpigeon) read as -1.

    Returns
    -------
    dict
        Scalar columns ``(T,)`` int64; ``pose (T, 24)``, ``world_pos_mm (T, 4, 3)``,
        ``world_rot (T, 4, 3, 3)`` float32.
    """
    db = connect(path, read_only=True)
    try:
        have = {row[1] for row in db.execute("PRAGMA table_info(frames)")}
        cols = [c if c in have else "NULL" for c in FRAME_COLUMNS]
        rows = db.execute(f"SELECT {', '.join(cols)} FROM frames ORDER BY frame_id").fetchall()
    finally:
        db.close()
    n_scalar = len(FRAME_COLUMNS) - len(POSE_COLUMNS)
    out = {}
    for j, name in enumerate(FRAME_COLUMNS[:n_scalar]):
        out[name] = np.array([-1 if r[j] is None else r[j] for r in rows], dtype=np.int64)
    for j, name in enumerate(POSE_COLUMNS, start=n_scalar):
        shape = _POSE_SHAPES[name]
        out[name] = (np.frombuffer(b"".join(r[j] for r in rows), dtype="<f4").reshape(-1, *shape)
                     if rows else np.zeros((0, *shape), np.float32))
    return out


def read_tracking(path) -> dict[str, np.ndarray]:
    """The closed-loop slots' tracking records (empty for a session without any).

    Returns
    -------
    dict
        ``frame_id (n,)`` int64, each of :data:`controller.records.TRACK_INT_COLUMNS` ``(n,)``
        int64 and of ``TRACK_FLOAT_COLUMNS`` ``(n,)`` float64; ``track_int (n, 6)`` and
        ``track_float (n, 10)`` (the same, as the record arrays).
    """
    db = connect(path, read_only=True)
    try:
        has = db.execute("SELECT name FROM sqlite_master WHERE type='table' AND name='tracking'").fetchone()
        rows = (db.execute(f"SELECT frame_id, {', '.join(TRACKING_COLUMNS)} FROM tracking ORDER BY frame_id")
                .fetchall() if has else [])
    finally:
        db.close()
    n_int = len(TRACK_INT_COLUMNS)
    ints = np.array([r[:1 + n_int] for r in rows], dtype=np.int64).reshape(-1, 1 + n_int)
    floats = np.array([r[1 + n_int:] for r in rows], dtype=np.float64).reshape(-1, len(TRACK_FLOAT_COLUMNS))
    out = {"frame_id": ints[:, 0], "track_int": ints[:, 1:], "track_float": floats}
    out.update({c: ints[:, 1 + j] for j, c in enumerate(TRACK_INT_COLUMNS)})
    out.update({c: floats[:, j] for j, c in enumerate(TRACK_FLOAT_COLUMNS)})
    return out


def closed_loop_summary(frames: dict, track: dict, meta: dict) -> dict:
    """Latency and state of the closed-loop slots: sample device time / receive time -> present.

    Only slots presented while tracking count for the latencies (their sample steered the bird).
    """
    if len(track["frame_id"]) == 0:
        return {"frames": 0}
    ids = frames["frame_id"]
    at = np.clip(np.searchsorted(ids, track["frame_id"]), 0, max(len(ids) - 1, 0))
    presented = np.where((len(ids) > 0) & (ids[at] == track["frame_id"]), frames["presented_ns"][at], -1) \
        if len(ids) else np.full(len(track["frame_id"]), -1)
    used = (track["track_state"] == TrackState.TRACKING) & (presented >= 0)
    p = presented[used]
    return {"frames": int(len(track["frame_id"])),
            "states": _counts(track["track_state"], TrackState),
            "device_to_present": _stats_us(p - track["sample_device_ns"][used]),
            "receive_to_present": _stats_us(p - track["sample_receive_ns"][used]),
            "read_to_present": _stats_us(p - track["sample_read_ns"][used]),
            "sample_age_at_read": _stats_us((track["sample_read_ns"] - track["sample_receive_ns"])[used]),
            "tracker": meta.get("tracking_counters", {})}


def _stats_us(values_ns: np.ndarray) -> dict:
    if len(values_ns) == 0:
        return {"n": 0}
    us = values_ns / 1000.0
    p = np.percentile(us, [50, 95, 99, 99.9])
    return {"n": int(len(us)), "mean_us": float(us.mean()), "p50_us": float(p[0]),
            "p95_us": float(p[1]), "p99_us": float(p[2]), "p99_9_us": float(p[3]),
            "max_us": float(us.max())}


def lateness_us(values_ns: np.ndarray) -> dict:
    """``{n, median, p99, p99_9, max}`` in µs of ``presented_ns - scheduled_ns`` (shown frames)."""
    st = _stats_us(values_ns)
    if not st["n"]:
        return {"n": 0}
    return {"n": st["n"], "median": st["p50_us"], "p99": st["p99_us"], "p99_9": st["p99_9_us"],
            "max": st["max_us"]}


def _longest_run(flags: np.ndarray) -> int:
    best = cur = 0
    for f in flags:
        cur = cur + 1 if f else 0
        best = max(best, cur)
    return best


def _counts(codes: np.ndarray, enum_cls, skip=()) -> dict:
    """How many of ``codes`` have each value, by the enum's lower-case name (unknown codes by number)."""
    out = {}
    for value, n in zip(*np.unique(codes, return_counts=True)):
        if int(value) in skip:
            continue
        try:
            name = enum_cls(int(value)).name.lower()
        except ValueError:
            name = str(int(value))
        out[name] = int(n)
    return out


def _stages(s: dict, pipelined: bool) -> dict:
    """Where the time of a shown frame went (µs stats per stage)."""
    if not pipelined:  # everything inside the slot, after the wake-up
        return {"model": _stats_us(s["pose_ready_ns"] - s["started_ns"]),
                "render": _stats_us(s["render_done_ns"] - s["pose_ready_ns"]),
                "present": _stats_us(s["presented_ns"] - s["render_done_ns"]),
                "pulse": _stats_us(s["pulse_ns"] - s["presented_ns"])}
    return {"content_lead": _stats_us(s["scheduled_ns"] - s["pose_ready_ns"]),
            "render": _stats_us(s["render_done_ns"] - s["render_start_ns"]),
            "render_lead": _stats_us(s["scheduled_ns"] - s["render_done_ns"]),
            "present": _stats_us(s["presented_ns"] - s["started_ns"]),
            "pulse": _stats_us(s["pulse_ns"] - s["presented_ns"])}


def end_state(meta: dict, events: list[dict]) -> dict:
    """How the session ended: ``clean_end`` (a ``session_end`` event and the writer's
    ``log_stats`` meta: the log was closed) and ``end_reason`` (stop, shutdown, fault;
    None when the daemon was killed or crashed before closing the log)."""
    ends = [e for e in events if e["kind"] == "session_end"]
    return {"clean_end": bool(ends) and "log_stats" in meta,
            "end_reason": ends[-1]["detail"].get("reason") if ends else None}


def summarize(path) -> dict:
    """Timing stats, drops and sync gaps of a session (``vpigeon session summary``).

    Lateness is measured where the bird meets it: ``presented_ns - scheduled_ns``;
    a frame is *late* when presented more than one period after its deadline.
    ``wake_lateness`` (``started_ns - scheduled_ns``) is the loop's own wake-up, a
    diagnostic.
    """
    from controller.records import DropReason
    f = read_frames(path)
    meta = read_meta(path)
    events = read_events(path)
    shown = f["dropped"] == 0
    s = {k: f[k][shown] for k in ("started_ns", "scheduled_ns", "pose_ready_ns", "render_start_ns",
                                   "render_done_ns", "presented_ns", "pulse_ns", "device_pulse_us",
                                   "device_pulse_host_ns", "photodiode_host_ns")}
    acked = s["device_pulse_us"] >= 0
    mapped = s["device_pulse_host_ns"] >= 0  # ACKs whose device time maps to host time (clock synced)
    seen = s["photodiode_host_ns"] >= 0
    n = int(len(f["frame_id"]))
    period_ns = meta.get("period_ns", 0)
    lateness = s["presented_ns"] - s["scheduled_ns"]
    render_ahead = int(meta.get("config", {}).get("loop", {}).get("render_ahead", 0) or 0)
    return {
        "session": str(Path(path)), "seed": meta.get("seed"), "mode": meta.get("mode"),
        "display_hz": meta.get("display_hz"), "render_ahead": render_ahead, "frames": n,
        "presented": int(shown.sum()), "dropped": int(n - shown.sum()),
        "dropped_frames": f["frame_id"][~shown].tolist()[:1000],
        "drop_reasons": _counts(f["drop_reason"][~shown], DropReason),
        "longest_drop_run": _longest_run(~shown),
        "late": int((lateness > period_ns).sum()),
        "duration_s": n * period_ns / 1e9,
        "present_lateness_us": lateness_us(lateness),
        "wake_lateness": _stats_us(s["started_ns"] - s["scheduled_ns"]),
        "stages": _stages(s, render_ahead > 0),
        "present_interval": _stats_us(np.diff(s["presented_ns"])),
        "sync": {"acked": int(acked.sum()), "missing_acks": int((~acked).sum()),
                 "on_the_wire": int(np.isin(f["pulse_status"][shown], [int(c) for c in ON_THE_WIRE]).sum()),
                 "longest_ack_gap": _longest_run(~acked),
                 "pulse_status": _pulse_status_counts(f["pulse_status"]),
                 "pulse_to_device_edge": _stats_us((s["device_pulse_host_ns"] - s["pulse_ns"])[mapped]),
                 "present_to_device_edge": _stats_us((s["device_pulse_host_ns"] - s["presented_ns"])[mapped]),
                 "photodiode_seen": int(seen.sum()), "missing_photodiode": int((~seen).sum()),
                 "present_to_photodiode": _stats_us((s["photodiode_host_ns"] - s["presented_ns"])[seen])},
        "events": {k: sum(1 for e in events if e["kind"] == k) for k in sorted({e["kind"] for e in events})},
        **end_state(meta, events),
        "closed_loop": closed_loop_summary(f, read_tracking(path), meta),
    }


def _pulse_status_counts(codes: np.ndarray) -> dict:
    """Per-frame pulse outcomes by name (``firmware_bridge.pulses.PulseStatus``), asked-for pulses only."""
    from firmware_bridge.pulses import PulseStatus
    from controller.records import PULSE_NOT_ASKED
    return _counts(codes, PulseStatus, skip=(PULSE_NOT_ASKED,))


def verdict_line(s: dict, max_drop_fraction: float = 0.001) -> str:
    """One line for the end of a session: frames, drops, late, lateness p99.9, pulse -> edge p99."""
    frames, dropped = s["frames"], s["dropped"]
    frac = dropped / frames if frames else 0.0
    lat = s["present_lateness_us"]
    edge = s["sync"]["pulse_to_device_edge"]
    ok = frames > 0 and frac <= max_drop_fraction and s["late"] == 0
    parts = [f"{'OK' if ok else 'WARNING'}: {frames} frames, {dropped} dropped ({100 * frac:.2f} %)",
             f"{s['late']} late",
             f"present lateness p99.9 {lat['p99_9'] / 1000:.3f} ms" if lat.get("n") else "none presented",
             f"pulse->edge p99 {edge['p99_us'] / 1000:.3f} ms" if edge.get("n") else "pulse->edge n/a"]
    return ", ".join(parts)
