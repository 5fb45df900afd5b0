"""``vpigeon session summary SESSION [--json]``, ``vpigeon session export SESSION --csv|--npz [--out F]``."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from controller.kinematics import SEGMENTS
from controller.records import MODE_NAMES
from controller.session_read import read_frames, read_meta, summarize


def _fmt_stats(name: str, st: dict) -> str:
    if not st.get("n"):
        return f"  {name:<22} (none)"
    return (f"  {name:<22} p50 {st['p50_us']:9.1f}  p95 {st['p95_us']:9.1f}  p99 {st['p99_us']:9.1f}"
            f"  max {st['max_us']:9.1f} µs  (n={st['n']})")


def format_summary(s: dict) -> str:
    """The human-readable summary."""
    lines = [f"session {s['session']}",
             f"  frames {s['frames']} ({s['duration_s']:.2f} s at {s['display_hz']} Hz), "
             f"presented {s['presented']}, dropped {s['dropped']} "
             f"(longest run {s['longest_drop_run']}), shown late {s['late']}",
             _fmt_stats("lateness (start)", s["lateness"]),
             *[_fmt_stats(f"stage {k}", v) for k, v in s["stages"].items()],
             _fmt_stats("present interval", s["present_interval"])]
    y = s["sync"]
    lines += [f"  sync: {y['acked']} ACKs, {y['missing_acks']} presented frames without ACK "
              f"(longest gap {y['longest_ack_gap']}); photodiode on {y['photodiode_seen']}, "
              f"missing {y['missing_photodiode']}",
              _fmt_stats("pulse -> device edge", y["pulse_to_device_edge"]),
              _fmt_stats("present -> photodiode", y["present_to_photodiode"]),
              "  events: " + ", ".join(f"{k} {v}" for k, v in s["events"].items()),
              f"  end: log closed cleanly ({s['end_reason']})" if s["clean_end"] else "  end: NOT CLEAN -- the log was "
              "never closed (daemon killed or crashed); up to the last 0.5 s of frames may be missing"]
    return "\n".join(lines)


def export_npz(session: Path, out: Path) -> Path:
    frames = read_frames(session)
    np.savez_compressed(out, meta=json.dumps(read_meta(session)), **frames)
    return out


def export_csv(session: Path, out: Path) -> Path:
    f = read_frames(session)
    scalar = [k for k in f if f[k].ndim == 1]
    header = scalar + [f"pose_{i}" for i in range(24)]
    header += [f"{seg}_{a}_mm" for seg in SEGMENTS for a in "xyz"]
    header += [f"{seg}_R{i}{j}" for seg in SEGMENTS for i in range(3) for j in range(3)]
    with open(out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for t in range(len(f["frame_id"])):
            row = [int(f[k][t]) for k in scalar]
            row[scalar.index("mode")] = MODE_NAMES.get(row[scalar.index("mode")], "?")
            w.writerow(row + [repr(float(v)) for v in f["pose"][t]]
                       + [repr(float(v)) for v in f["world_pos_mm"][t].ravel()]
                       + [repr(float(v)) for v in f["world_rot"][t].ravel()])
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vpigeon session", description="Inspect a session log.")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("summary", help="timing stats, drops, sync gaps")
    s.add_argument("session", type=Path)
    s.add_argument("--json", action="store_true")
    e = sub.add_parser("export", help="frames to CSV or NPZ")
    e.add_argument("session", type=Path)
    fmt = e.add_mutually_exclusive_group(required=True)
    fmt.add_argument("--csv", action="store_true")
    fmt.add_argument("--npz", action="store_true")
    e.add_argument("--out", type=Path, help="output file (default: next to the session)")
    args = p.parse_args(argv[1:])
    if args.cmd == "summary":
        summary = summarize(args.session)
        print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
        return 0
    ext = ".csv" if args.csv else ".npz"
    out = args.out or args.session.with_suffix(ext)
    (export_csv if args.csv else export_npz)(args.session, out)
    print(f"wrote {out}")
    return 0
