"""``vpigeon session list DIR``: one line per session (start, duration, labels, modes, timing, end).

Reads each ``*.sqlite`` of the folders given read-only, with aggregate
queries only (no pose BLOBs), so a folder of long sessions lists quickly; a
file that is not a readable session gets a line with its error instead of
stopping the list.
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path

from controller.session_log import connect
from controller.session_stats import late_threshold_ns, modes_played, session_end
from vpigeon.errors import SessionError

_COUNTS = ("SELECT count(*), coalesce(sum(dropped), 0), "
           "coalesce(sum(CASE WHEN dropped = 0 AND presented_ns >= 0 AND presented_ns - scheduled_ns > ? "
           "THEN 1 ELSE 0 END), 0) FROM frames")


def session_files(paths) -> list[Path]:
    """The session files named by ``paths``: files as given, folders' ``*.sqlite`` (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(p.glob("*.sqlite")))
        elif p.is_file():
            out.append(p)
        else:
            raise SessionError(f"{p}: no such session file or folder",
                               hint="give the session folder (session.log_dir of the rig config)")
    return out


def parse_day(text: str) -> datetime.date:
    """``YYYY-MM-DD``, ``today`` or ``yesterday`` (local time) -> a date; SessionError otherwise."""
    today = datetime.date.today()
    named = {"today": today, "yesterday": today - datetime.timedelta(days=1)}
    if text in named:
        return named[text]
    try:
        return datetime.date.fromisoformat(text)
    except ValueError:
        raise SessionError(f"--day {text!r} is not a date",
                           hint="write --day 2025-03-14, --day today or --day yesterday") from None


def started_on(path: Path, day: datetime.date) -> bool:
    """True when the session at ``path`` started on ``day`` (local time); False if unreadable."""
    try:
        db = connect(path, read_only=True)
    except SessionError:
        return False
    try:
        row = db.execute("SELECT value FROM meta WHERE key = 'started_utc'").fetchone()
    finally:
        db.close()
    try:
        start = datetime.datetime.fromisoformat(json.loads(row[0])) if row else None
    except (ValueError, TypeError):
        return False
    return start is not None and start.astimezone().date() == day


def session_row(path: Path) -> dict:
    """The list's facts of one session (``error`` set when it cannot be read)."""
    try:
        db = connect(path, read_only=True)
    except SessionError as exc:
        return {"path": str(path), "error": str(exc)}
    try:
        meta = {k: json.loads(v) for k, v in db.execute("SELECT key, value FROM meta")}
        events = [{"kind": k, "detail": json.loads(d or "{}")}
                  for k, d in db.execute("SELECT kind, detail FROM events ORDER BY id")]
        period_ns = int(meta.get("period_ns") or 0)
        frames, dropped, late = db.execute(_COUNTS, (late_threshold_ns(period_ns),)).fetchone()
    except Exception as exc:  # a damaged file: say so on its line
        return {"path": str(path), "error": f"{type(exc).__name__}: {exc}"}
    finally:
        db.close()
    return {"path": str(path), "start": meta.get("started_utc"), "duration_s": frames * period_ns / 1e9,
            "subject": meta.get("subject", ""), "condition": meta.get("condition", ""),
            "modes": modes_played(events), "frames": int(frames), "dropped": int(dropped),
            "late": int(late), "end": session_end(events, meta)}


def list_sessions(paths, day: datetime.date | None = None) -> list[dict]:
    """Rows of every session under ``paths`` (started on ``day``, if given), oldest first."""
    files = session_files(paths)
    if day is not None:
        files = [f for f in files if started_on(f, day)]
    rows = [session_row(p) for p in files]
    return sorted(rows, key=lambda r: (r.get("start") is None, r.get("start") or "", r["path"]))


def _local_time(iso: str | None) -> str:
    if not iso:
        return "?"
    try:
        return datetime.datetime.fromisoformat(iso).astimezone().strftime("%Y-%m-%d %H:%M:%S")
    except ValueError:
        return iso


def format_rows(rows: list[dict]) -> str:
    """The table ``vpigeon session list`` prints (times in local time)."""
    if not rows:
        return "no sessions"
    head = ("start", "duration", "subject", "condition", "modes", "frames", "drops", "late", "end", "file")
    table = []
    for r in rows:
        if "error" in r:
            table.append(("?", "", "", "", "", "", "", "", "unreadable", f"{r['path']}: {r['error']}"))
            continue
        table.append((_local_time(r["start"]), f"{r['duration_s']:.1f} s", r["subject"] or "-",
                      r["condition"] or "-", ",".join(r["modes"]) or "-", str(r["frames"]),
                      str(r["dropped"]), str(r["late"]), r["end"], Path(r["path"]).name))
    widths = [max(len(row[i]) for row in (head, *table)) for i in range(len(head) - 1)]
    right = {1, 5, 6, 7}
    lines = []
    for row in (head, *table):
        cells = [c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths))]
        lines.append("  ".join(cells + [row[-1]]).rstrip())
    return "\n".join(lines)
