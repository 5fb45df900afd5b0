"""The soak's accounting: the session log (read-only, after kill -9) against the host builds' edge logs.

:func:`account` joins every rising edge on the wire (each plug-in's own edge
log, CLOCK_MONOTONIC µs) to the frame whose pulse made it: an ACKED frame's
``device_pulse_us`` is that edge's time exactly; an edge no ACKED frame
names belongs to the latest frame whose pulse was written before it
(``pulse_ns``) -- logged FIRED (its ACK was lost and a later ACK_MASK said the
edge happened) or an edge without ACK. :func:`detection` finds, per fault, the daemon's first link
event after it. :func:`integrity` is ``PRAGMA integrity_check`` on the
killed session, read-only.
"""

from __future__ import annotations

import collections
import sqlite3
import urllib.parse
from pathlib import Path

import numpy as np

from benchmarks.bridge_edge import _edge_host_ns
from firmware_bridge.pulses import PulseStatus

#: the link event each fault should raise (corruption: none; its frames are resolved one by one)
EXPECTED_EVENT = {"unplug": "device_disconnect", "hang": "device_timeout", "reboot": "device_reboot"}
LINK_EVENTS = ("device_connect", "device_disconnect", "device_timeout", "device_reboot")
#: statuses a presented frame may end with (SENT is still open, NONE was never asked)
UNRESOLVED = (PulseStatus.SENT, PulseStatus.NONE)
#: frames presented this close to the last logged one are the kill -9 tail (their outcome may not be joined)
TAIL_NS = 2_000_000_000
DETECTION_TARGET_MS = 500.0
#: per-frame / per-edge lists in the report are cut to this many (their counts are complete)
LIST_MAX = 500


def integrity(path: Path) -> dict:
    """``PRAGMA integrity_check`` and a frame count, read-only (the -wal of a killed writer is read, kept)."""
    wal = Path(str(path) + "-wal")
    uri = f"file:{urllib.parse.quote(str(Path(path).resolve()))}?mode=ro"
    wal_bytes_before = wal.stat().st_size if wal.exists() else None
    db = sqlite3.connect(uri, uri=True)
    try:
        check = [r[0] for r in db.execute("PRAGMA integrity_check")]
        frames = db.execute("SELECT count(*) FROM frames").fetchone()[0]
    finally:
        db.close()
    return {"integrity_check": check[0] if len(check) == 1 else check, "frames_readable": int(frames),
            "wal_bytes": wal_bytes_before,
            "wal_unchanged": (wal.stat().st_size if wal.exists() else None) == wal_bytes_before}


def read_edges(instances: list[dict]) -> list[tuple[int, int, int]]:
    """Rising edges of every plug-in: ``(edge_us32, host_ns, instance)``, in time order."""
    out = []
    for inst in instances:
        path = Path(inst["edges"])
        if not path.exists():
            continue
        for line in path.read_text().split():
            t, level = line.split(",")
            if level == "1":
                out.append((int(t), _edge_host_ns(int(t), inst["plugged_ns"]), inst["index"]))
    out.sort(key=lambda e: e[1])
    return out


#: an edge whose ACK went missing this close to a fault (before its start, after its end) is put down to it
CAUSE_BEFORE_NS, CAUSE_AFTER_NS = 50_000_000, 600_000_000


def _cause(faults: list[dict], t_ns: int) -> str | None:
    """The fault an unACKED edge at ``t_ns`` is put down to (its ACK lost with it), or None."""
    for f in faults:
        if f["start_ns"] - CAUSE_BEFORE_NS <= t_ns <= f["end_ns"] + CAUSE_AFTER_NS:
            return f["kind"]
    return None


def _nearest_fault(faults: list[dict], t_ns: int) -> dict | None:
    """The latest fault that started at or before ``t_ns`` (kind, ms since its start and end)."""
    before = [f for f in faults if f["start_ns"] <= t_ns + 50_000_000]
    if not before:
        return None
    f = before[-1]
    return {"kind": f["kind"], "after_start_ms": round((t_ns - f["start_ns"]) / 1e6, 3),
            "after_end_ms": round((t_ns - f["end_ns"]) / 1e6, 3)}


def _pct_ms(values_ns) -> dict:
    a = np.asarray(values_ns, dtype=np.float64) / 1e6
    if a.size == 0:
        return {"n": 0}
    q = np.percentile(a, [50, 99, 99.9])
    return {"n": int(a.size), "median_ms": round(float(q[0]), 4), "p99_ms": round(float(q[1]), 4),
            "p99_9_ms": round(float(q[2]), 4), "max_ms": round(float(a.max()), 4)}


def _status_counts(codes) -> dict:
    c = collections.Counter(int(x) for x in codes)
    return {PulseStatus(k).name.lower(): n for k, n in sorted(c.items())}


def account(frames: dict, edges: list, faults: list[dict], max_pulse_delay_ms: float) -> dict:
    """Pulses on the wire vs pulses logged, every missing pulse's reason, late pulses (module docstring)."""
    presented = frames["dropped"] == 0
    last_ns = int(frames["presented_ns"][presented].max()) if presented.any() else 0
    window_end = last_ns - TAIL_NS
    in_window = presented & (frames["presented_ns"] < window_end)
    status = frames["pulse_status"]
    acked = status == int(PulseStatus.ACKED)
    by_us32 = {int(e[0]): e for e in edges}
    matched, acked_no_edge = set(), []
    late = {"edge_minus_present": [], "edge_minus_send": []}
    for i in np.flatnonzero(acked):
        e = by_us32.get(int(frames["device_pulse_us"][i]) % (1 << 32))
        if e is None or abs(e[1] - int(frames["pulse_ns"][i])) > 1_000_000_000:
            acked_no_edge.append(_frame_ref(frames, i, faults))
            continue
        matched.add(e[0])
        late["edge_minus_present"].append(e[1] - int(frames["presented_ns"][i]))
        late["edge_minus_send"].append(e[1] - int(frames["pulse_ns"][i]))
    unmatched = _orphan_edges([e for e in edges if e[0] not in matched], frames, faults, late)
    fired_edges = [o for o in unmatched if o["frame_status"] == "fired"]  # ACK lost, logged FIRED from a later ACK
    orphans = [o for o in unmatched if o["frame_status"] != "fired"]
    fired_ids = {o["frame_id"] for o in fired_edges}
    fired_no_edge = [_frame_ref(frames, i, faults) for i in np.flatnonzero(status == int(PulseStatus.FIRED))
                     if int(frames["frame_id"][i]) not in fired_ids]
    for o in orphans:
        if o["cause"] == "unexplained" and o["edge_host_ns"] >= window_end:
            o["cause"] = "kill -9 tail"  # its ACK may have come after the last commit
    limit_ns = max_pulse_delay_ms * 1e6
    unresolved = in_window & np.isin(status, [int(s) for s in UNRESOLVED])
    return {
        "frames": int(len(status)), "presented": int(presented.sum()), "dropped": int((~presented).sum()),
        "pulse_status": _status_counts(status[presented]),
        "pulse_status_window": _status_counts(status[in_window]),
        "tail": {"frames": int((presented & ~in_window).sum()), "seconds": TAIL_NS / 1e9,
                 "pulse_status": _status_counts(status[presented & ~in_window])},
        "unaccounted": int(unresolved.sum()),
        "unaccounted_frames": frames["frame_id"][unresolved].tolist()[:50],
        "acked": int(acked.sum()), "edges_on_wire": len(edges),
        "edges_in_window": sum(1 for e in edges if e[1] < window_end),
        "acked_in_window": int((acked & in_window).sum()),
        "acked_with_edge": len(matched), "acked_without_edge": acked_no_edge[:LIST_MAX],
        "acked_without_edge_count": len(acked_no_edge),
        "fired": int((status == int(PulseStatus.FIRED)).sum()), "fired_with_edge": len(fired_edges),
        "fired_without_edge": fired_no_edge[:LIST_MAX], "fired_without_edge_count": len(fired_no_edge),
        "edges_without_ack": orphans[:LIST_MAX], "edges_without_ack_count": len(orphans),
        "window_end_ns": window_end,
        "edges_without_ack_by_status": dict(collections.Counter(o["frame_status"] for o in orphans)),
        "edges_without_ack_in_window": sum(1 for o in orphans
                                           if o["edge_host_ns"] < window_end and o["cause"] != "kill -9 tail"),
        "edges_without_ack_by_cause": dict(collections.Counter(o["cause"] for o in orphans)),
        "edge_minus_present": _pct_ms(late["edge_minus_present"]),
        "edge_minus_send": _pct_ms(late["edge_minus_send"]),
        "late_vs_present": sum(1 for d in late["edge_minus_present"] if d > limit_ns),
        "late_vs_send": sum(1 for d in late["edge_minus_send"] if d > limit_ns),
        "max_pulse_delay_ms": max_pulse_delay_ms, "ack_mapping_error": clock_error(frames),
    }


def _frame_ref(frames: dict, i: int, faults: list[dict]) -> dict:
    t = int(frames["pulse_ns"][i])
    return {"frame_id": int(frames["frame_id"][i]), "status": PulseStatus(int(frames["pulse_status"][i])).name.lower(),
            "pulse_ns": t, "fault": _nearest_fault(faults, t)}


#: immediate outcomes of a pulse that was not written (an edge cannot be theirs)
NOT_WRITTEN = (PulseStatus.NONE, PulseStatus.NO_DEVICE, PulseStatus.WOULD_BLOCK, PulseStatus.CONTENDED,
               PulseStatus.QUEUE_FULL)
#: an edge further than this after every unACKED pulse write is not theirs
ORPHAN_MAX_NS = 100_000_000


def _orphan_edges(edges: list, frames: dict, faults: list[dict], late: dict) -> list[dict]:
    """Edges no ACKED frame names: each belongs to the frame, not ACKED, presented last before it.

    A pulse is written between its frame's ``presented_ns`` and ``pulse_ns`` (taken
    when ``send_pulse`` returned: a loop thread preempted after the write logs it
    late), so the latest present before an edge, not the latest ``pulse_ns``, names
    the write it can belong to (with ``pulse_ns`` an edge 4 µs before it was given
    to the frame before, 8.5 ms "late", in a 60-minute run). An edge after the
    newest logged pulse belongs to a frame the kill -9 kept out of the log.
    """
    logged = frames["pulse_ns"] >= 0
    newest = int(frames["pulse_ns"][logged].max()) if logged.any() else -1
    cand = logged & ~np.isin(frames["pulse_status"], [int(s) for s in NOT_WRITTEN + (PulseStatus.ACKED,)])
    order = np.flatnonzero(cand)[np.argsort(frames["presented_ns"][cand], kind="stable")]
    times = frames["presented_ns"][order]
    out = []
    for us32, host_ns, inst in edges:
        j = int(np.searchsorted(times, host_ns, side="right")) - 1
        ref = {"edge_us32": us32, "edge_host_ns": host_ns, "instance": inst, "fault": _nearest_fault(faults, host_ns)}
        cause = _cause(faults, host_ns)
        ref["cause"] = f"ACK lost: {cause}" if cause else "unexplained"
        if host_ns > newest:
            ref.update(frame_id=None, frame_status="not in the log (kill -9)", cause="kill -9 tail")
        elif j < 0 or host_ns - int(times[j]) > ORPHAN_MAX_NS:
            ref.update(frame_id=None, frame_status="no frame")
        else:
            i = order[j]
            ref.update(frame_id=int(frames["frame_id"][i]),
                       frame_status=PulseStatus(int(frames["pulse_status"][i])).name.lower(),
                       edge_minus_send_ms=round((host_ns - int(frames["pulse_ns"][i])) / 1e6, 4))
            late["edge_minus_send"].append(host_ns - int(frames["pulse_ns"][i]))
            late["edge_minus_present"].append(host_ns - int(frames["presented_ns"][i]))
        out.append(ref)
    return out


def clock_error(frames: dict) -> dict:
    """The sync client's device -> host mapping against the truth (the host build's clock is CLOCK_MONOTONIC):
    ``device_pulse_host_ns`` minus the edge's real host time, per ACKED frame, ms."""
    ok = (frames["pulse_status"] == int(PulseStatus.ACKED)) & (frames["device_pulse_host_ns"] >= 0)
    idx = np.flatnonzero(ok)
    err = [int(frames["device_pulse_host_ns"][i]) - _edge_host_ns(int(frames["device_pulse_us"][i]) % (1 << 32),
                                                                  int(frames["pulse_ns"][i])) for i in idx]
    a = np.abs(np.asarray(err, dtype=np.float64))
    return {**_pct_ms(a), "over_1ms": int((a > 1e6).sum()),
            "worst_frame_id": int(frames["frame_id"][idx[int(a.argmax())]]) if a.size else None}


def _lost_during(frames: dict, f: dict) -> dict:
    """Presented frames whose pulse was asked during fault ``f`` (or just after) and not ACKED, by status."""
    t = frames["pulse_ns"]
    hit = ((frames["dropped"] == 0) & (t >= f["start_ns"] - CAUSE_BEFORE_NS) & (t <= f["end_ns"] + CAUSE_AFTER_NS)
           & (frames["pulse_status"] != int(PulseStatus.ACKED)))
    return _status_counts(frames["pulse_status"][hit])


def detection(faults: list[dict], events: list[dict], liveness_ms: float, frames: dict) -> dict:
    """Per fault: the first link event after it (ms), the reconnect after it ended, the frames it cost;
    then per-kind stats."""
    link = [e for e in events if e["kind"] in LINK_EVENTS and e["host_ns"] is not None]
    rows, claimed = [], set()
    for k, f in enumerate(faults):
        until = faults[k + 1]["start_ns"] if k + 1 < len(faults) else float("inf")
        seen = [e for e in link if f["start_ns"] <= e["host_ns"] < until]
        claimed.update(e["id"] for e in seen)
        first = next((e for e in seen if e["kind"] != "device_connect"), None)
        back = next((e for e in seen if e["kind"] == "device_connect" and e["host_ns"] >= f["end_ns"]), None)
        rows.append({**{key: f[key] for key in ("kind", "start_ns", "duration_s")},
                     "expected": EXPECTED_EVENT.get(f["kind"]),
                     "event": first["kind"] if first else None,
                     "first_frame_id": first["frame_id"] if first else None,
                     "detection_ms": round((first["host_ns"] - f["start_ns"]) / 1e6, 3) if first else None,
                     "reconnect_ms": round((back["host_ns"] - f["end_ns"]) / 1e6, 3) if back else None,
                     "events": [e["kind"] for e in seen], "frames_not_acked": _lost_during(frames, f)})
    stray = [{"kind": e["kind"], "host_ns": e["host_ns"], "frame_id": e["frame_id"]}
             for e in link if e["id"] not in claimed]
    return {"faults": rows, "by_kind": _detection_stats(rows, liveness_ms), "events_before_first_fault": stray}


def _detection_stats(rows: list[dict], liveness_ms: float) -> dict:
    out = {}
    for kind in sorted({r["kind"] for r in rows}):
        mine = [r for r in rows if r["kind"] == kind]
        expected = EXPECTED_EVENT.get(kind)
        # a hang shorter than the liveness timeout is, by design, not a timeout
        due = [r for r in mine if expected and not (kind == "hang" and r["duration_s"] * 1e3 <= liveness_ms)]
        hit = [r["detection_ms"] for r in due if r["event"] == expected]
        lost = collections.Counter()
        for r in mine:
            lost.update(r["frames_not_acked"])
        out[kind] = {"faults": len(mine), "expected_event": expected, "due": len(due), "detected": len(hit),
                     "frames_not_acked": dict(lost),
                     "reconnect_max_ms": max((r["reconnect_ms"] for r in mine if r["reconnect_ms"] is not None),
                                             default=None),
                     "wrong_event": sorted({r["event"] for r in due if r["event"] not in (expected, None)}),
                     "median_ms": float(np.median(hit)) if hit else None, "max_ms": max(hit) if hit else None,
                     "over_target": sum(1 for d in hit if d > DETECTION_TARGET_MS),
                     "undetected_short": len(mine) - len(due),
                     "events_seen": dict(collections.Counter(r["event"] for r in mine if r["event"]))}
    return out
