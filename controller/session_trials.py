"""Playback trials kept inside the session file: their sha256 and a copy of their bytes.

Table ``trials(id, frame_id, path, sha256, size_bytes, data)``: one row per
trial a session played (from its ``mode`` events: at session start or a later
``ctl mode playback --trial FILE``), with ``frame_id`` the slot it applied
from. ``data`` holds the file's bytes the first time a sha256 appears in the
session (NULL for a repeat of the same content). So ``vpigeon replay`` plays
the exact bytes the session played when the original has moved, and says so
when the original has changed since.
"""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

from vpigeon.errors import SessionError

SCHEMA = """CREATE TABLE IF NOT EXISTS trials (
  id INTEGER PRIMARY KEY AUTOINCREMENT, frame_id INTEGER, path TEXT NOT NULL,
  sha256 TEXT NOT NULL, size_bytes INTEGER NOT NULL, data BLOB)"""


def create_table(db: sqlite3.Connection) -> None:
    with db:
        db.execute(SCHEMA)


def store_trial(db: sqlite3.Connection, frame_id: int, path: str | Path) -> dict:
    """Hash ``path`` and record it in the session (bytes on first sight of the hash); returns the row.

    Raises
    ------
    OSError
        When the file cannot be read (the caller logs it; the session goes on).
    """
    data = Path(path).read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    with db:
        seen = db.execute("SELECT 1 FROM trials WHERE sha256 = ? AND data IS NOT NULL LIMIT 1",
                          (digest,)).fetchone()
        db.execute("INSERT INTO trials (frame_id, path, sha256, size_bytes, data) VALUES (?, ?, ?, ?, ?)",
                   (frame_id, str(path), digest, len(data), None if seen else data))
    return {"frame_id": frame_id, "path": str(path), "sha256": digest, "size_bytes": len(data)}


def read_trials(db: sqlite3.Connection) -> list[dict]:
    """Every trial row (without the bytes), in the order they were played; [] for older sessions."""
    try:
        rows = db.execute("SELECT frame_id, path, sha256, size_bytes FROM trials ORDER BY id").fetchall()
    except sqlite3.OperationalError:  # a session from before the trials table
        return []
    return [{"frame_id": f, "path": p, "sha256": s, "size_bytes": n} for f, p, s, n in rows]


def trial_bytes(db: sqlite3.Connection, sha256: str, session: str | Path = "") -> bytes:
    """The stored copy of the trial with this sha256."""
    row = db.execute("SELECT data FROM trials WHERE sha256 = ? AND data IS NOT NULL LIMIT 1",
                     (sha256,)).fetchone()
    if row is None:
        raise SessionError(f"{session}: no stored copy of the trial with sha256 {sha256}",
                           hint="replay it with the original file in place")
    data = bytes(row[0])
    if hashlib.sha256(data).hexdigest() != sha256:
        raise SessionError(f"{session}: the stored copy of trial {sha256[:12]} is damaged "
                           "(its sha256 does not match)", hint="the session file is corrupt")
    return data


def trial_at(trials: list[dict], path: str, frame_id: int) -> dict | None:
    """The row recorded for ``path`` at the latest ``frame_id`` <= the given one."""
    rows = [t for t in trials if t["path"] == str(path) and (t["frame_id"] or 0) <= frame_id]
    return rows[-1] if rows else None
