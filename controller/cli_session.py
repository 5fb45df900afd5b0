"""``vpigeon session``: list, summarise, report on and export session logs.

    vpigeon session list DIR... [--day DAY] [--json]
    vpigeon session summary SESSION [--json]
    vpigeon session report SESSION_OR_DIR... --out DIR [--day DAY] [--config rig.toml]
    vpigeon session export SESSION --csv|--npz|--nwb [--out FILE]


Exports carry the live bird's track of closed-loop slots: the ``tracking``
table's columns (:data:`controller.session_log.TRACKING_COLUMNS`), aligned to the
frames (NPZ: ``track_<column>`` arrays, -1 / NaN where a frame has none; CSV: the
same columns, empty where a frame has none).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from controller.kinematics import SEGMENTS
from controller.records import MODE_NAMES, TRACK_FLOAT_COLUMNS, TRACK_INT_COLUMNS
from controller.session_read import read_frames, read_meta, read_tracking, summarize, verdict_line
from vpigeon.cliutil import ArgumentParser, output_dir, output_file
from vpigeon.errors import SessionError


def _fmt_stats(name: str, st: dict) -> str:
    if not st.get("n"):
        return f"  {name:<22} (none)"
    return (f"  {name:<22} p50 {st['p50_us']:9.1f}  p95 {st['p95_us']:9.1f}  p99 {st['p99_us']:9.1f}"
            f"  max {st['max_us']:9.1f} µs  (n={st['n']})")


def _fmt_lateness(st: dict) -> str:
    if not st.get("n"):
        return "  present lateness       (none presented)"
    return (f"  present lateness       p50 {st['median']:9.1f}  p99 {st['p99']:9.1f}  "
            f"p99.9 {st['p99_9']:9.1f}  max {st['max']:9.1f} µs  (presented - scheduled)")


def format_summary(s: dict) -> str:
    """The human-readable summary."""
    reasons = ", ".join(f"{k} {v}" for k, v in s.get("drop_reasons", {}).items()) or "none"
    lines = [f"session {s['session']}",
             f"  frames {s['frames']} ({s['duration_s']:.2f} s at {s['display_hz']} Hz, render ahead "
             f"{s.get('render_ahead', 0)}), presented {s['presented']}, dropped {s['dropped']} "
             f"(longest run {s['longest_drop_run']}; {reasons}), late {s['late']} "
             "(presented > 1 period after the deadline)",
             _fmt_lateness(s["present_lateness_us"]),
             _fmt_stats("wake-up lateness", s["wake_lateness"]),
             *[_fmt_stats(f"stage {k}", v) for k, v in s["stages"].items()],
             _fmt_stats("present interval", s["present_interval"])]
    y = s["sync"]
    lines += [f"  sync: {y['acked']} ACKs, {y['missing_acks']} presented frames without ACK "
              f"(longest gap {y['longest_ack_gap']}); photodiode on {y['photodiode_seen']}, "
              f"missing {y['missing_photodiode']}",
              _fmt_stats("pulse -> device edge", y["pulse_to_device_edge"]),
              _fmt_stats("present -> photodiode", y["present_to_photodiode"]),
              "  pulses: " + (", ".join(f"{k} {v}" for k, v in y.get("pulse_status", {}).items())
                              or "no status reported"),
              "  events: " + ", ".join(f"{k} {v}" for k, v in s["events"].items()),
              *_closed_loop_lines(s.get("closed_loop", {})),
              f"  end: log closed cleanly ({s['end_reason']})" if s["clean_end"] else "  end: NOT CLEAN -- the log was "
              "never closed (daemon killed or crashed); up to the last 0.5 s of frames may be missing",
              "  verdict: " + verdict_line(s)]
    return "\n".join(lines)


def track_by_frame(frames: dict, track: dict) -> dict[str, np.ndarray]:
    """The tracking columns aligned to ``frames`` (``track_<column>``: int -1, float NaN where none)."""
    n = len(frames["frame_id"])
    row = np.searchsorted(frames["frame_id"], track["frame_id"])
    keep = (row < n) & (frames["frame_id"][np.minimum(row, max(n - 1, 0))] == track["frame_id"]) if n else row < 0
    out = {}
    for c in TRACK_INT_COLUMNS + TRACK_FLOAT_COLUMNS:
        column = np.full(n, -1, np.int64) if c in TRACK_INT_COLUMNS else np.full(n, np.nan)
        column[row[keep]] = track[c][keep]
        out[f"track_{c}"] = column
    return out


def _closed_loop_lines(c: dict) -> list[str]:
    if not c.get("frames"):
        return []
    states = ", ".join(f"{k} {v}" for k, v in c["states"].items())
    t = c.get("tracker", {})
    rejected = ", ".join(f"{k[9:]} {v}" for k, v in t.items() if k.startswith("rejected_") and v) or "none"
    return [f"  closed loop: {c['frames']} frames ({states}); tracker received {t.get('received', '?')}, "
            f"accepted {t.get('accepted', '?')}, rejected: {rejected}",
            _fmt_stats("sample device -> present", c["device_to_present"]),
            _fmt_stats("sample receive -> present", c["receive_to_present"]),
            _fmt_stats("sample read -> present", c["read_to_present"])]


def export_npz(session: Path, out: Path) -> Path:
    frames = read_frames(session)
    track = track_by_frame(frames, read_tracking(session))
    np.savez_compressed(out, meta=json.dumps(read_meta(session)), **frames, **track)
    return out


def export_csv(session: Path, out: Path) -> Path:
    f = read_frames(session)
    track = track_by_frame(f, read_tracking(session))
    scalar = [k for k in f if f[k].ndim == 1]
    header = scalar + [f"pose_{i}" for i in range(24)]
    header += [f"{seg}_{a}_mm" for seg in SEGMENTS for a in "xyz"]
    header += [f"{seg}_R{i}{j}" for seg in SEGMENTS for i in range(3) for j in range(3)]
    header += list(TRACK_INT_COLUMNS + TRACK_FLOAT_COLUMNS)
    with open(out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for t in range(len(f["frame_id"])):
            row = [int(f[k][t]) for k in scalar]
            row[scalar.index("mode")] = MODE_NAMES.get(row[scalar.index("mode")], "?")
            has_track = track["track_track_state"][t] >= 0
            w.writerow(row + [repr(float(v)) for v in f["pose"][t]]
                       + [repr(float(v)) for v in f["world_pos_mm"][t].ravel()]
                       + [repr(float(v)) for v in f["world_rot"][t].ravel()]
                       + [(int(track[f"track_{c}"][t]) if has_track else "") for c in TRACK_INT_COLUMNS]
                       + [(repr(float(track[f"track_{c}"][t])) if has_track else "") for c in TRACK_FLOAT_COLUMNS])
    return out


_EXPORTS = {"csv": ".csv", "npz": ".npz", "nwb": ".nwb"}


def _parser() -> ArgumentParser:
    p = ArgumentParser(prog="vpigeon session", description="Inspect session logs.")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    ls = sub.add_parser("list", help="one line per session of a folder")
    ls.add_argument("paths", nargs="+", type=Path, metavar="DIR", help="session folder(s) or files")
    ls.add_argument("--day", help="only sessions started on this day: YYYY-MM-DD, today, yesterday")
    ls.add_argument("--json", action="store_true")
    s = sub.add_parser("summary", help="timing stats, drops, sync gaps")
    s.add_argument("session", type=Path)
    s.add_argument("--json", action="store_true")
    r = sub.add_parser("report", help="HTML page per session (plots, provenance, verdict)")
    r.add_argument("sessions", nargs="+", type=Path, metavar="SESSION",
                   help="session files, or folders (all their sessions: the report of a day)")
    r.add_argument("--out", type=Path, required=True, help="output folder (created when missing)")
    r.add_argument("--day", help="only sessions started on this day: YYYY-MM-DD, today, yesterday")
    r.add_argument("--config", help="rig TOML whose [report] thresholds judge (default: the session's)")
    e = sub.add_parser("export", help="frames to CSV, NPZ or NWB")
    e.add_argument("session", type=Path)
    fmt = e.add_mutually_exclusive_group(required=True)
    for name in _EXPORTS:
        fmt.add_argument(f"--{name}", action="store_true")
    e.add_argument("--out", type=Path, help="output file (default: next to the session; folders are created)")
    return p


def _session_file(path: Path) -> Path:
    if path.is_dir():
        raise SessionError(f"{path} is a folder, not a session file",
                           hint=f"`vpigeon session list {path}` lists its sessions; give one .sqlite file")
    return path


def _cmd_list(args) -> int:
    from controller.session_list import format_rows, list_sessions, parse_day
    rows = list_sessions(args.paths, parse_day(args.day) if args.day else None)
    print(json.dumps(rows, indent=2) if args.json else format_rows(rows))
    return 0


def _cmd_report(args) -> int:
    from controller import config
    from controller.session_list import parse_day, session_files, started_on
    from controller.session_report import report_session, write_index
    override = config.load(args.config).report if args.config else None
    files = session_files(args.sessions)
    if args.day:
        day = parse_day(args.day)
        files = [f for f in files if started_on(f, day)]
    if not files:
        raise SessionError(f"no session files in {', '.join(map(str, args.sessions))}"
                           + (f" started on {args.day}" if args.day else ""),
                           hint="give .sqlite session files or the folder that holds them")
    out = output_dir(args.out)
    rows = []
    for path in files:
        row = report_session(path, out, override)
        rows.append(row)
        print(f"{row['page']}: {row['verdict']}")
    if len(rows) > 1:
        print(f"wrote {write_index(rows, out)}")
    return 0


def _cmd_export(args) -> int:
    kind = next(k for k in _EXPORTS if getattr(args, k))
    session = _session_file(args.session)
    if not session.is_file():
        read_meta(session)  # the reader's error: no such session file
    out = output_file(args.out or session.with_suffix(_EXPORTS[kind]), what=f"{kind.upper()} export")
    if kind == "nwb":
        from controller.session_nwb import export_nwb
        export_nwb(session, out)
    else:
        (export_csv if kind == "csv" else export_npz)(session, out)
    print(f"wrote {out}")
    return 0


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv[1:])
    if args.cmd == "list":
        return _cmd_list(args)
    if args.cmd == "report":
        return _cmd_report(args)
    if args.cmd == "export":
        return _cmd_export(args)
    summary = summarize(_session_file(args.session))
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0
