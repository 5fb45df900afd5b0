"""The session log: one SQLite file per session, WAL mode, written by a background thread.

The loop only fills fixed-size records in a :class:`controller.records.FrameRing`
and calls :meth:`SessionLog.event` for rare events. A writer thread wakes every
``flush_interval_s`` and commits, in one transaction: the new frame rows, the
queued events, and the sync join (device ACKs matched to frames by frame id;
photodiode edges matched to the latest presented frame of the same patch
polarity at the edge's host time minus the expected display latency).

Crash safety: WAL journal with ``synchronous=NORMAL`` -- a committed
transaction survives the death of the process (``kill -9``) and the file is
never left corrupt; at most the last flush interval (<= 0.5 s) is lost.

Tables: ``meta(key, value JSON)``, ``frames`` (one row per display slot,
columns :data:`FRAME_COLUMNS`), ``events(id, host_ns, frame_id, kind, detail
JSON)``. Poses are little-endian float32 BLOBs: ``pose`` (24,),
``world_pos_mm`` (4, 3), ``world_rot`` (4, 3, 3). ``tracking`` has one row per
closed-loop slot (frame_id and :data:`TRACKING_COLUMNS`: the sample it used,
the live bird's pose as REAL, i.e. float64, exact for replay, and the
behaviour's output); the writer adds a ``tracking_lost`` event where the
loop fell back to the open-loop gait and ``tracking_resumed`` where it came back.
"""

from __future__ import annotations

import json
import logging
import queue
import sqlite3
import threading
import time
import urllib.parse
from pathlib import Path

import numpy as np


from controller.realtime import Role, step_down
from firmware_bridge import messages as m
from firmware_bridge.pulses import FATE_UNKNOWN, PulseStatus
from controller.records import (COL_FRAME, COL_PRESENTED, FLAG_COLUMNS, TCOL_READ, TCOL_STATE,
                                TIME_COLUMNS, TRACK_FLOAT_COLUMNS, TRACK_INT_COLUMNS, FrameRing, TrackState)
from vpigeon.errors import SessionError

logger = logging.getLogger(__name__)

SYNC_COLUMNS = ("device_pulse_us", "device_pulse_host_ns", "photodiode_us", "photodiode_host_ns")
POSE_COLUMNS = ("pose", "world_pos_mm", "world_rot")
FRAME_COLUMNS = TIME_COLUMNS + FLAG_COLUMNS + SYNC_COLUMNS + POSE_COLUMNS
TRACKING_COLUMNS = TRACK_INT_COLUMNS + TRACK_FLOAT_COLUMNS
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS frames (
  frame_id INTEGER PRIMARY KEY,
  {", ".join(f"{c} INTEGER" for c in TIME_COLUMNS[1:] + FLAG_COLUMNS + SYNC_COLUMNS)},
  pose BLOB, world_pos_mm BLOB, world_rot BLOB);
CREATE INDEX IF NOT EXISTS frames_presented ON frames (presented_ns);
CREATE TABLE IF NOT EXISTS tracking (
  frame_id INTEGER PRIMARY KEY,
  {", ".join(f"{c} INTEGER" for c in TRACK_INT_COLUMNS)},
  {", ".join(f"{c} REAL" for c in TRACK_FLOAT_COLUMNS)});
CREATE TABLE IF NOT EXISTS events (
  id INTEGER PRIMARY KEY AUTOINCREMENT, host_ns INTEGER, frame_id INTEGER,
  kind TEXT NOT NULL, detail TEXT);
"""
_INSERT = (f"INSERT OR REPLACE INTO frames ({', '.join(TIME_COLUMNS + FLAG_COLUMNS + POSE_COLUMNS)}) "
           f"VALUES ({', '.join('?' * (len(TIME_COLUMNS) + len(FLAG_COLUMNS) + len(POSE_COLUMNS)))})")
_INSERT_TRACKING = (f"INSERT OR REPLACE INTO tracking (frame_id, {', '.join(TRACKING_COLUMNS)}) "
                    f"VALUES ({', '.join('?' * (1 + len(TRACKING_COLUMNS)))})")
#: statuses a later ACK or FIRED replaces: still SENT, or left fate-unknown by a link loss (a device that came
#: back without a reboot may still report the edge: the frame is revised)
_REVISABLE = ", ".join(str(int(s)) for s in sorted((PulseStatus.SENT, *FATE_UNKNOWN)))
_JOIN_ACK = (f"UPDATE frames SET device_pulse_us = ?, device_pulse_host_ns = ?, pulse_status = CASE "
             f"WHEN pulse_status IN ({_REVISABLE}) THEN {int(PulseStatus.ACKED)} ELSE pulse_status END "
             "WHERE frame_id = ?")
#: what the device's HEARTBEAT count of edges makes of a NO_ACK pulse (PulseLedger.count_edges)
_SETTLED = f"{int(PulseStatus.FIRED)}, {int(PulseStatus.NO_EDGE)}"
#: a SENT pulse's later outcome (no ACK, BUSY, link down...) replaces SENT in its frame's row; FIRED also
#: replaces a link-loss status; FIRED or NO_EDGE replaces NO_ACK
_JOIN_OUTCOME = (f"UPDATE frames SET pulse_status = ?1 WHERE frame_id = ?2 AND (pulse_status = {int(PulseStatus.SENT)} "
                 f"OR (?1 = {int(PulseStatus.FIRED)} AND pulse_status IN ({_REVISABLE})) "
                 f"OR (?1 IN ({_SETTLED}) AND pulse_status = {int(PulseStatus.NO_ACK)}))")
_FRAME_EXISTS = "SELECT 1 FROM frames WHERE frame_id = ?"
#: how often the writer stores the sync device's counters in ``meta.device_counters`` (kill -9 keeps them)
COUNTERS_EVERY_S = 5.0
_JOIN_PD = ("UPDATE frames SET photodiode_us = ?, photodiode_host_ns = ? WHERE frame_id = ("
            "SELECT frame_id FROM frames WHERE presented_ns >= 0 AND presented_ns <= ? "
            "AND patch_on = ? AND dropped = 0 AND photodiode_host_ns IS NULL "
            "ORDER BY presented_ns DESC LIMIT 1)")
_PENDING_MAX_AGE_S = 10.0


def connect(path: str | Path, create: bool = False, read_only: bool = False) -> sqlite3.Connection:
    """Open a session file; refuse a missing or non-session file.

    ``create``: the writer (WAL mode, ``synchronous=NORMAL``, schema).
    ``read_only``: a reader (``session summary``/``export``/``replay``) that
    changes nothing: SQLite URI ``mode=ro`` and no journal pragma, so a
    killed session's ``-wal``/``-shm`` are read, not checkpointed away; a
    session with no ``-wal`` file (closed cleanly, no writer) is opened
    ``immutable`` so that not even an empty ``-wal``/``-shm`` is created.
    """
    path = Path(path)
    if not create and not path.is_file():
        hint = ("give a session .sqlite file; `vpigeon session list DIR` lists a folder's sessions"
                if path.is_dir() else "check the path; `vpigeon session list DIR` lists the sessions")
        raise SessionError(f"{path}: no such session file", hint=hint)
    if read_only:
        wal = path.with_name(path.name + "-wal").exists()
        uri = f"file:{urllib.parse.quote(str(path.resolve()))}?mode=ro{'' if wal else '&immutable=1'}"
        try:
            db = sqlite3.connect(uri, uri=True, timeout=10.0, check_same_thread=False)
        except sqlite3.Error as exc:
            raise SessionError(f"{path}: cannot open the session log ({exc})") from None
    else:
        db = sqlite3.connect(str(path), timeout=10.0, check_same_thread=False)
    try:
        if not read_only:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=NORMAL")
        if create:
            db.executescript(_SCHEMA)
        else:
            db.execute("SELECT count(*) FROM frames").fetchone()
    except sqlite3.DatabaseError as exc:
        db.close()
        raise SessionError(f"{path}: not a vpigeon session log ({exc})",
                           hint="give a .sqlite file written by `vpigeon run`") from None
    return db


class SessionLog:
    """Background writer of one session.

    Parameters
    ----------
    path : str or Path
        The new ``.sqlite`` file.
    ring : FrameRing
        The loop's record ring (drained by the writer thread).
    metadata : dict
        Session metadata, one JSON value per key.
    flush_interval_s : float
        Commit period of the writer thread (s), <= 0.5.
    sync_source : object, optional
        Has ``drain_acks()`` / ``drain_photodiode()`` (``SyncEventSource``).
    display_latency_ns : int
        Expected photodiode delay after present, for the photodiode join.
    """

    def __init__(self, path, ring: FrameRing, metadata: dict, flush_interval_s: float = 0.25,
                 sync_source=None, display_latency_ns: int = 0, period_ns: int = 8_333_333):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            raise SessionError(f"{self.path}: session file exists already",
                               hint="use a new session name or remove the old file")
        self.ring = ring
        self.flush_interval_s = float(flush_interval_s)
        self.sync_source = sync_source
        self._pd_offset_ns = int(display_latency_ns) - period_ns // 2
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._pending_acks: list = []
        self._pending_pd: list = []
        self._pending_outcomes: list = []  # (frame_id, PulseStatus, None, flushes waited)
        self._counters_due = 0.0
        self._device_messages = DeviceMessageTally()
        self._last_presented_ns = -1
        self._track_state = TrackState.NONE
        self.frames_written = 0
        self.unjoined_acks = 0
        self.unjoined_photodiode = 0
        self.unjoined_outcomes = 0
        self._stop = threading.Event()
        self._final = False
        self._db = connect(self.path, create=True)
        with self._db:
            self._db.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                                 [(k, json.dumps(v)) for k, v in metadata.items()])
        self._thread = threading.Thread(target=self._run, name="vpigeon-session-log", daemon=True)

    def start(self) -> "SessionLog":
        self._thread.start()
        return self

    def event(self, kind: str, frame_id: int | None = None, detail: dict | None = None,
              host_ns: int | None = None) -> None:
        """Queue an event (mode change, device connect/disconnect, error); thread-safe."""
        self._events.put((host_ns if host_ns is not None else time.monotonic_ns(), frame_id, kind,
                          json.dumps(detail or {})))

    def set_meta(self, key: str, value) -> None:
        self._events.put(("meta", key, json.dumps(value)))

    def close(self) -> None:
        """Flush everything, stop the thread, close the file."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10.0)
        else:
            self._final = True
            self.flush()
        stats = {"frames_written": self.frames_written, "ring_overruns": self.ring.overruns,
                 "unjoined_acks": self.unjoined_acks, "unjoined_photodiode": self.unjoined_photodiode,
                 "unjoined_pulse_outcomes": self.unjoined_outcomes}
        with self._db:
            self._db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", ("log_stats", json.dumps(stats)))
        self._db.close()

    def _run(self) -> None:
        step_down(Role.LOG)  # started by the loop thread: do not keep its real-time priority
        while not self._stop.wait(self.flush_interval_s):
            self._flush_logged()
        self._flush_logged()
        self._final = True  # last pass: what is still unjoined now stays unjoined
        self._flush_logged()

    def _flush_logged(self) -> None:
        try:
            self.flush()
        except Exception as exc:  # keep the writer alive; the loop must not die of a log error
            logger.error("session log %s: flush failed: %s", self.path, exc)

    def flush(self) -> int:
        """Write what is queued now in one transaction; returns the frame rows written."""
        batch = self.ring.take()
        rows = _frame_rows(batch) if batch is not None else []
        tracking = self._tracking_rows(batch) if batch is not None else []
        if batch is not None:
            self._last_presented_ns = max(self._last_presented_ns, int(batch["times"][:, COL_PRESENTED].max()))
        events, metas = [], []
        while not self._events.empty():
            item = self._events.get()
            (metas if item[0] == "meta" else events).append(item)
        self._collect_sync()
        with self._db:
            if rows:
                self._db.executemany(_INSERT, rows)
            if tracking:
                self._db.executemany(_INSERT_TRACKING, tracking)
            if events:
                self._db.executemany("INSERT INTO events (host_ns, frame_id, kind, detail) "
                                     "VALUES (?, ?, ?, ?)", events)
            for _, key, value in metas:
                self._db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))
            self._join_sync()
        self.frames_written += len(rows)
        return len(rows)

    def _tracking_rows(self, batch: dict) -> list[tuple]:
        """Rows of the closed-loop slots of ``batch``; queues an event at each fallback and return."""
        ti, tf = batch["track_int"], batch["track_float"]
        frame_ids = batch["times"][:, COL_FRAME]
        out = []
        for i in np.flatnonzero(ti[:, TCOL_STATE] != TrackState.NONE).tolist() if len(ti) else []:
            out.append((int(frame_ids[i]), *ti[i].tolist(), *tf[i].tolist()))
        for i, state in enumerate(ti[:, TCOL_STATE].tolist()):
            before, self._track_state = self._track_state, state
            lost = state in (TrackState.LOST, TrackState.NO_SAMPLE)
            if lost and before in (TrackState.NONE, TrackState.TRACKING):
                kind = "tracking_lost"
            elif state == TrackState.TRACKING and before in (TrackState.LOST, TrackState.NO_SAMPLE):
                kind = "tracking_resumed"
            else:
                continue
            self.event(kind, int(frame_ids[i]), {"state": TrackState(state).name.lower()},
                       host_ns=int(ti[i, TCOL_READ]))
        return out

    def _collect_sync(self) -> None:
        src = self.sync_source
        if src is None:
            return
        if hasattr(src, "drain_acks"):
            self._pending_acks.extend((int(r[0]), int(r[1]), _host_or_none(r[2]), 0)
                                      for r in src.drain_acks())
        if hasattr(src, "drain_photodiode"):
            self._pending_pd.extend((int(r[0]), int(r[1]), _host_or_none(r[2]), 0)
                                    for r in src.drain_photodiode())
        if hasattr(src, "drain_missing"):
            self._pending_outcomes.extend((int(r[0]), int(r[1]), None, 0) for r in src.drain_missing())
        if hasattr(src, "drain_events"):  # the device's own HEARTBEATs and ERRORs (its counters)
            self._device_messages.add(src.drain_events())
        counters = getattr(src, "counters", None)
        if counters is not None and time.monotonic() >= self._counters_due:
            self._counters_due = time.monotonic() + COUNTERS_EVERY_S
            self.set_meta("device_counters", counters())
            self.set_meta("device_messages", self._device_messages.as_dict())
        if hasattr(src, "drain_link_events"):  # connect / disconnect / timeout / reboot, at the first frame hit
            url = getattr(getattr(getattr(src, "link", None), "transport", None), "url", None)
            for kind, first_frame, host_ns, detail in src.drain_link_events():
                self.event(getattr(kind, "value", str(kind)), first_frame if first_frame >= 0 else None,
                           {"url": url, "detail": detail}, host_ns=host_ns)

    def _join_sync(self) -> None:
        """Join pending sync records; each is ``(a, device_us, host_ns, flushes_waited)``."""
        keep = []
        for frame_id, device_us, host_ns, age in self._pending_acks:
            cur = self._db.execute(_JOIN_ACK, (device_us, host_ns, frame_id))
            if cur.rowcount == 0:
                keep.append((frame_id, device_us, host_ns, age + 1))  # its frame is not logged yet
        self._pending_acks = self._expire(keep, "unjoined_acks")
        keep = []
        for edge, device_us, host_ns, age in self._pending_pd:
            if host_ns is None or host_ns - self._pd_offset_ns > self._last_presented_ns:
                keep.append((edge, device_us, host_ns, age + 1))  # unmapped yet, or frame not logged yet
                continue
            cur = self._db.execute(_JOIN_PD, (device_us, host_ns, host_ns - self._pd_offset_ns, edge))
            if cur.rowcount == 0:
                self.unjoined_photodiode += 1
        self._pending_pd = self._expire(keep, "unjoined_photodiode")
        keep = []
        for frame_id, status, _, age in self._pending_outcomes:
            cur = self._db.execute(_JOIN_OUTCOME, (status, frame_id))
            if cur.rowcount == 0 and self._db.execute(_FRAME_EXISTS, (frame_id,)).fetchone() is None:
                keep.append((frame_id, status, None, age + 1))  # its frame is not logged yet
        self._pending_outcomes = self._expire(keep, "unjoined_outcomes")

    def _expire(self, pending: list, counter: str) -> list:
        """Give up on records pending for ~10 s of flushes (or all of them on the last flush)."""
        max_age = 0 if self._final else int(_PENDING_MAX_AGE_S / self.flush_interval_s)
        fresh = [p for p in pending if p[3] <= max_age]
        setattr(self, counter, getattr(self, counter) + len(pending) - len(fresh))
        return fresh


def _host_or_none(value):
    """Mapped host ns, or None while the device clock is not synced (-1)."""
    return None if value is None or value < 0 else int(value)


def _frame_rows(batch: dict) -> list[tuple]:
    times, flags = batch["times"].tolist(), batch["flags"].tolist()
    pose, pos, rot = batch["pose"], batch["world_pos_mm"], batch["world_rot"]
    return [(*times[i], *flags[i], pose[i].astype("<f4").tobytes(),
             pos[i].astype("<f4").tobytes(), rot[i].astype("<f4").tobytes())
            for i in range(len(times))]


class DeviceMessageTally:
    """The sync device's own messages, drained so none overflows: counts by name, its latest HEARTBEAT.

    ERRORs count by code (``error_late``, ``error_bad_crc``, ...); the latest
    HEARTBEAT's fields are the device's view (pulses emitted, frames received,
    receive errors, replies dropped) beside the host's ``device_counters``.
    """

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.heartbeat: dict | None = None

    def add(self, messages) -> None:
        """Count ``messages`` (``SyncClient.drain_events()``)."""
        for msg in messages:
            name = m.NAME_OF.get(type(msg), type(msg).__name__).lower()
            if type(msg) is m.Error:
                name = "error_" + m.ERROR_CODES.get(msg.code, str(msg.code)).lower()
            elif type(msg) is m.Heartbeat:
                self.heartbeat = {f: getattr(msg, f) for f in m.field_names(m.Heartbeat)}
            self.counts[name] = self.counts.get(name, 0) + 1

    def as_dict(self) -> dict:
        return {"counts": dict(self.counts), "latest_heartbeat": self.heartbeat}
