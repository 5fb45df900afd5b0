"""``vpigeon session report SESSION... --out DIR``: one self-contained HTML page per session.

Each page (``DIR/<session>.html``) holds, with its PNGs embedded (base64)
and also written to ``DIR/<session>/``:

- the **verdict line**: usable / NOT usable against the ``[report]``
  thresholds (the session's config, or ``--config``), and whether the session
  ended cleanly or was cut off;
- key figures: frames, drops, late frames, present lateness
  (``presented_ns - scheduled_ns``) percentiles, present intervals, sync;
- plots: frame intervals over time, the lateness histogram, pulse -> device
  edge and present -> photodiode latency, the virtual bird's path in the
  arena, and the mode / event / drop timeline;
- every drop batch with its likely cause;
- the provenance table (subject, condition, notes, config and its hash,
  bundle and its hash, calibration, monitor and size, software and commit,
  host, trials with their sha256) and the config text as read.

With several sessions ``DIR/index.html`` lists them (one line each, with the
verdict): the report of a day.
"""

from __future__ import annotations

import base64
import datetime
import html
import json
from pathlib import Path

from controller import session_plots as plots
from controller.session_figures import session_figures, thresholds, verdict_line
from controller.session_read import read_events, read_frames, read_meta
from controller.session_log import connect
from controller.session_stats import lateness_ns
from controller.session_trials import read_trials
from vpigeon.cliutil import output_dir

_STYLE = """body{font-family:sans-serif;max-width:60em;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;
vertical-align:top}.ok{background:#e3f4e3;padding:.4em}.bad{background:#fbe3e3;padding:.4em}
img{max-width:100%}pre{background:#f6f6f6;padding:.5em;overflow-x:auto}"""


def load_session(path: Path) -> tuple[dict, dict, list[dict], list[dict]]:
    """(frames, meta, events, trials) of one session file."""
    frames, meta, events = read_frames(path), read_meta(path), read_events(path)
    db = connect(path, read_only=True)
    try:
        trials = read_trials(db)
    finally:
        db.close()
    return frames, meta, events, trials


def render_plots(f: dict, meta: dict, events: list[dict], fig: dict, limits: dict) -> dict[str, bytes]:
    """name -> PNG bytes of every plot of the page."""
    t0 = int(meta.get("t0_ns") or (f["scheduled_ns"][0] if len(f["scheduled_ns"]) else 0))
    arena = (meta.get("config") or {}).get("arena") or {}
    return {"intervals": plots.plot_intervals(f, t0, fig["period_ms"]),
            "lateness": plots.plot_lateness(lateness_ns(f) / 1e6, fig["period_ms"],
                                            float(limits["max_p99_lateness_ms"])),
            "sync": plots.plot_sync(f),
            "path": plots.plot_path(f, arena),
            "timeline": plots.plot_timeline(fig["mode_spans"], fig["period_ms"], events, f)}


def provenance_rows(meta: dict, trials: list[dict]) -> list[tuple[str, str]]:
    """(field, value) rows of the provenance table."""
    cal = meta.get("calibration") or {}
    disp = meta.get("display") or {}
    ver = meta.get("versions") or {}
    git = ver.get("git") or {}
    rig = meta.get("rig") or {}
    rows = [("subject", meta.get("subject") or "-"), ("condition", meta.get("condition") or "-"),
            ("notes", meta.get("notes") or "-"), ("started (UTC)", meta.get("started_utc") or "?"),
            ("mode, seed", f"{meta.get('mode')}, {meta.get('seed')}"),
            ("config", f"{(meta.get('config') or {}).get('source', '?')} (sha256 "
                       f"{meta.get('config_sha256') or '-'})"
                       + (" — changed on disk since the daemon started"
                          if meta.get("config_changed_since_start") else "")),
            ("bundle", f"{meta.get('bundle')} (sha256 {meta.get('bundle_sha256') or '-'})"),
            ("calibration", f"{cal.get('file')} (sha256 {cal.get('sha256')})" if cal.get("file") else "none"),
            ("display", f"{disp.get('target', '?')} {'x'.join(map(str, disp.get('size_px', [])))} on "
                        f"{disp.get('monitor', '?')}" if disp else "not recorded"),
            ("refresh", f"{meta.get('display_hz')} Hz display, model {meta.get('model_fps')} fps"),
            ("sync device", json.dumps(rig.get("sync")) if rig.get("sync") else
             str((meta.get("config") or {}).get("sync", {}).get("url"))),
            ("software", f"vpigeon {ver.get('vpigeon')}, commit {git.get('commit', 'unknown')}"
                         + (" (dirty)" if git.get("dirty") else "")
                         + f"; Python {ver.get('python')}, numpy {ver.get('numpy')}, "
                           f"onnxruntime {ver.get('onnxruntime')}"),
            ("host", f"{(meta.get('host') or {}).get('hostname')} ({(meta.get('host') or {}).get('platform')})"),
            ("realtime", json.dumps(meta.get("realtime"))),
            ("log stats", json.dumps(meta.get("log_stats")) if "log_stats" in meta else "missing (cut off)")]
    rows += [(f"trial @ frame {t['frame_id']}", f"{t['path']} (sha256 {t['sha256']}, {t['size_bytes']} bytes)")
             for t in trials]
    return rows


def _table(rows, head=None) -> str:
    out = ["<table>"]
    if head:
        out.append("<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in head) + "</tr>")
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>")
    return "\n".join(out + ["</table>"])


def _ms(st: dict, key: str) -> str:
    return f"{st[key]:.3f}" if st.get("n") else "-"


def figures_rows(fig: dict) -> list[tuple[str, str]]:
    lat, itv, sync = fig["lateness"], fig["present_interval"], fig["sync"]
    pct = lambda v: "-" if v is None else f"{100 * v:.3f} %"  # noqa: E731
    return [("frames (slots)", f"{fig['frames']} ({fig['duration_s']:.1f} s)"),
            ("shown / dropped", f"{fig['shown']} / {fig['dropped']} ({pct(fig['drop_fraction'])})"),
            ("late (> one period)", f"{fig['late']} ({pct(fig['late_fraction'])})"),
            ("lateness p50 / p95 / p99 / max (ms)",
             " / ".join(_ms(lat, k) for k in ("p50_ms", "p95_ms", "p99_ms", "max_ms"))),
            ("present interval p50 / p99 / max (ms)",
             " / ".join(_ms(itv, k) for k in ("p50_ms", "p99_ms", "max_ms"))),
            ("sync ACKs", f"{sync['acked']} (missing {pct(sync['missing_ack_fraction'])})"),
            ("pulse -> device edge p50 / p99 (ms)",
             " / ".join(_ms(sync["pulse_to_edge"], k) for k in ("p50_ms", "p99_ms"))),
            ("photodiode edges", f"{sync['photodiode_seen']} (missing {pct(sync['missing_photodiode_fraction'])})"),
            ("present -> photodiode p50 / p99 (ms)",
             " / ".join(_ms(sync["present_to_photodiode"], k) for k in ("p50_ms", "p99_ms"))),
            ("modes", ", ".join(fig["modes"]) or "-"), ("end", fig["end"])]


def render_page(name: str, fig: dict, pngs: dict[str, bytes], meta: dict, trials: list[dict]) -> str:
    """The HTML page of one session (self-contained: PNGs inline)."""
    ok = fig["usable"]
    verdict = verdict_line(fig)
    checks = [(c["name"], "-" if c["value"] is None else f"{c['value']:.4g}{c['unit']}",
               f"{c['limit']:g}{c['unit']}", "ok" if c["ok"] else "FAIL") for c in fig["checks"]]
    causes: dict[str, int] = {}
    for d in fig["drops"]:
        key = d["cause"].split(" (")[0]
        causes[key] = causes.get(key, 0) + d["length"]
    imgs = "\n".join(f'<h3>{html.escape(k)}</h3><img alt="{k}" src="data:image/png;base64,'
                     f'{base64.b64encode(v).decode()}">' for k, v in pngs.items())
    text = meta.get("config_text")
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>vpigeon session {html.escape(name)}</title>
<style>{_STYLE}</style></head><body>
<h1>Session {html.escape(name)}</h1>
<p class="{'ok' if ok else 'bad'}"><b>verdict: {html.escape(verdict)}</b></p>
<h2>Checks</h2>{_table(checks, ("check", "value", "limit", ""))}
<h2>Figures</h2>{_table(figures_rows(fig))}
<h2>Drops</h2><p>{fig['dropped']} dropped slots in {len(fig['drops'])} batches.</p>
{_table(sorted(causes.items(), key=lambda kv: -kv[1]), ("cause", "slots")) if causes else ""}
{_table([(d['frame'], d['length'], d['cause']) for d in fig['drops'][:200]], ("first frame", "slots", "cause"))
 if fig['drops'] else ""}
<h2>Plots</h2>{imgs}
<h2>Provenance</h2>{_table(provenance_rows(meta, trials))}
<h2>Config as read</h2><pre>{html.escape(text) if text else "(not recorded)"}</pre>
<p><small>written by vpigeon session report, {datetime.datetime.now().isoformat(timespec="seconds")}
</small></p></body></html>
"""


def report_session(path: Path, out_dir: Path, override=None) -> dict:
    """Write ``out_dir/<stem>.html`` and ``out_dir/<stem>/*.png``; returns the page's summary row."""
    f, meta, events, trials = load_session(path)
    limits = thresholds(meta, override)
    fig = session_figures(f, meta, events, limits)
    pngs = render_plots(f, meta, events, fig, limits)
    png_dir = output_dir(out_dir / path.stem)
    for key, data in pngs.items():
        (png_dir / f"{key}.png").write_bytes(data)
    page = out_dir / f"{path.stem}.html"
    page.write_text(render_page(path.name, fig, pngs, meta, trials), encoding="utf-8")
    return {"session": str(path), "page": str(page), "start": meta.get("started_utc"),
            "subject": meta.get("subject", ""), "condition": meta.get("condition", ""),
            "frames": fig["frames"], "dropped": fig["dropped"], "late": fig["late"],
            "p99_lateness_ms": fig["p99_lateness_ms"], "end": fig["end"], "usable": fig["usable"],
            "verdict": verdict_line(fig)}


def write_index(rows: list[dict], out_dir: Path) -> Path:
    """``out_dir/index.html``: one line per session with its verdict and a link to its page."""
    body = [(r["start"] or "?", r["subject"] or "-", r["condition"] or "-", r["frames"], r["dropped"],
             r["late"], "-" if r["p99_lateness_ms"] is None else f"{r['p99_lateness_ms']:.2f}", r["end"],
             r["verdict"]) for r in rows]
    table = _table(body, ("start", "subject", "condition", "frames", "drops", "late", "p99 lateness (ms)",
                          "end", "verdict"))
    links = "".join(f'<li><a href="{html.escape(Path(r["page"]).name)}">{html.escape(Path(r["session"]).name)}'
                    f"</a></li>" for r in rows)
    usable = sum(r["usable"] for r in rows)
    page = out_dir / "index.html"
    page.write_text(f"""<!DOCTYPE html><html><head><meta charset="utf-8"><title>vpigeon sessions</title>
<style>{_STYLE}</style></head><body><h1>{len(rows)} sessions, {usable} usable</h1>{table}<ul>{links}</ul>
</body></html>
""", encoding="utf-8")
    return page

