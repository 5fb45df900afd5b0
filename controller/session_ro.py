"""Opening a session file read-only: the one helper the session tools (list, report, replay) use.

``sqlite3.connect("file:PATH?mode=ro", uri=True)``: nothing is written, not
even the journal mode, so a session of a running daemon, a cut-off session
(kill -9, its ``-wal`` file still there) or a file on a read-only share can
be read. Missing files and files that are not sessions raise
:class:`vpigeon.errors.SessionError`.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from urllib.parse import quote

from vpigeon.errors import SessionError


def connect_ro(path: str | Path) -> sqlite3.Connection:
    """Open ``path`` read-only; raise :class:`SessionError` unless it is a session log."""
    path = Path(path)
    if not path.is_file():
        hint = ("give a session .sqlite file; `vpigeon session list DIR` lists a folder's sessions"
                if path.is_dir() else "check the path; `vpigeon session list DIR` lists the sessions")
        raise SessionError(f"{path}: no such session file", hint=hint)
    db = sqlite3.connect(f"file:{quote(str(path.resolve()))}?mode=ro", uri=True, timeout=10.0)
    try:
        db.execute("SELECT count(*) FROM frames").fetchone()
        db.execute("SELECT count(*) FROM meta").fetchone()
    except sqlite3.DatabaseError as exc:
        db.close()
        raise SessionError(f"{path}: not a vpigeon session log ({exc})",
                           hint="give a .sqlite file written by `vpigeon run`") from None
    return db
