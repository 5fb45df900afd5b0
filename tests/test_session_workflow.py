"""A lab's day through the real daemon: what it says, what each session records, list and report.

One daemon process (small bundle, sim:// device, headless): start with subject /
condition / notes through `vpigeon ctl`, switch to playback of a trial, stop; then
the start-up block and the state changes in its log output, the provenance in the
session, the trial copy (replay after the trial moved or changed), `session list`,
`session report`, and ctl's readable / JSON output and exit codes.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import re
import signal
import sqlite3

import pytest

from controller.cli_session import main as session_main
from controller.replay import replay
from controller.session_list import list_sessions
from controller.session_read import read_meta
from controller.session_log import connect
from controller.session_trials import read_trials
from vpigeon.cli import main as cli_main
from conftest import require_egl
from helpers.daemon import start_daemon, stop_daemon, wait_frames, wait_socket, write_config


@pytest.fixture(scope="module")
def capsys_module():
    """Output of the in-process CLI calls of a module fixture (pytest's capsys is per test)."""
    import contextlib
    import io
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        yield lambda: (out.getvalue(), err.getvalue())


@pytest.fixture(scope="module")
def day(tmp_path_factory, rig_bundle, capsys_module):
    require_egl()
    tmp = tmp_path_factory.mktemp("day")
    cfg = write_config(tmp, rig_bundle, extra='[report]\nmax_drop_fraction = 1.0\n'
                       'max_late_fraction = 1.0\nmax_p99_lateness_ms = 10000.0\n'
                       'max_missing_ack_fraction = 1.0\n')
    cfg.write_text(cfg.read_text().replace("seed = 5", 'seed = 5\ncondition = "default-condition"'))
    from model_export import container
    from model_export.synth import synthesize
    trial = tmp / "trial.npz"
    container.save(trial, synthesize(120, seed=3).data)
    sock = tmp / "ctl.sock"
    proc = start_daemon(cfg)
    facts = {"tmp": tmp, "cfg": cfg, "trial": trial, "trial_sha": hashlib.sha256(trial.read_bytes()).hexdigest()}
    try:
        wait_socket(sock, proc)
        ctl = ["ctl", "--socket", str(sock)]
        facts["start_rc"] = cli_main([*ctl, "start", "--subject", "P17", "--notes", "first day\nquiet"])
        wait_frames(sock, 60)
        facts["mode_rc"] = cli_main([*ctl, "mode", "playback", "--trial", str(trial)])
        wait_frames(sock, 150)
        facts["bad_rc"] = cli_main([*ctl, "mode", "playback"])  # no trial: the daemon refuses
        facts["stop_rc"] = cli_main([*ctl, "--json", "stop"])
        facts["rc"], facts["output"] = stop_daemon(proc)
        facts["ctl_out"], facts["ctl_err"] = capsys_module()
    finally:
        if proc.poll() is None:
            proc.kill()
    (facts["session"],) = sorted((tmp / "sessions").glob("*.sqlite"))
    yield facts


def test_daemon_says_what_it_runs_and_its_state_changes(day):
    out = day["output"]
    assert day["rc"] == 0, out
    for line in ("starting", "config:", "bundle:", "target:", "calibration:", "sync device:", "control:",
                 "sessions:"):
        assert line in out, (line, out)
    assert str(day["cfg"]) in out and "sim://" in out and str(day["tmp"] / "ctl.sock") in out
    assert re.search(r"bundle: .*sha256 [0-9a-f]{12}", out)
    assert re.search(r"session started: .*session-.*\.sqlite .*subject 'P17'", out)
    assert re.search(r"mode playback \(trial .*trial\.npz\) from frame \d+", out)
    assert re.search(r"session ended \(stop\) after \d+ frames, \d+ dropped", out)
    # no per-frame logging: a few lines for hundreds of frames
    assert len(out.splitlines()) < 40, out


def test_ctl_prints_words_json_and_exits_2_on_refusal(day):
    assert day["start_rc"] == day["mode_rc"] == day["stop_rc"] == 0
    assert day["bad_rc"] == 2
    out, err = day["ctl_out"], day["ctl_err"]
    assert re.search(r"^session started: .*\.sqlite$", out, re.M)
    assert re.search(r"^mode playback from frame \d+$", out, re.M)
    assert "error: daemon refused `mode`: playback needs a trial" in err and "\nhint: " in err
    stop = json.loads(out[out.index("{"):])  # --json: the daemon's reply
    assert stop["ok"] and stop["session"] == str(day["session"])


def test_every_session_records_its_provenance(day):
    meta = read_meta(day["session"])
    assert meta["subject"] == "P17" and meta["notes"] == "first day\nquiet"
    assert meta["condition"] == "default-condition"  # the [session] default
    assert meta["config_text"] == day["cfg"].read_text()
    assert meta["config_sha256"] == hashlib.sha256(day["cfg"].read_bytes()).hexdigest()
    assert meta["config_changed_since_start"] is False
    assert re.fullmatch(r"[0-9a-f]{64}", meta["bundle_sha256"])
    assert meta["display"]["size_px"] == [96, 64] and meta["display"]["monitor"] == "headless"
    assert meta["versions"]["vpigeon"] and "git" in meta["versions"]
    assert meta["rig"]["sync"]["url"].startswith("sim://") and meta["rig"]["sync"]["firmware"]
    assert meta["calibration_sha256"] is None  # no calibration file configured
    db = connect(day["session"], read_only=True)
    try:
        trials = read_trials(db)
    finally:
        db.close()
    assert [t["sha256"] for t in trials] == [day["trial_sha"]] and trials[0]["frame_id"] > 0


def test_replay_uses_the_stored_trial_when_the_original_moves_or_changes(day, tmp_path):
    session, trial = day["session"], day["trial"]
    assert replay(session).ok and replay(session).notes == []
    moved = tmp_path / "elsewhere.npz"
    trial.rename(moved)
    try:
        result = replay(session)
        assert result.ok and "moved or is gone" in result.notes[0]
        trial.write_bytes(moved.read_bytes()[:-7] + b"changed")
        result = replay(session)
        assert result.ok, result
        assert f"trial {trial} changed since the session: sha256" in result.notes[0]
        assert day["trial_sha"] in result.notes[0]
    finally:
        trial.unlink(missing_ok=True)
        moved.rename(trial)


def test_session_list_one_line_per_session(day, capsys):
    (row,) = list_sessions([day["session"].parent])
    assert row["subject"] == "P17" and row["condition"] == "default-condition"
    assert row["modes"] == ["generate", "playback"] and row["end"] == "stop"
    assert row["frames"] >= 150 and 0 <= row["dropped"] <= row["frames"] and row["duration_s"] > 1
    assert session_main(["session", "list", str(day["session"].parent)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:3] == ["start", "duration", "subject"] and len(lines) == 2
    assert "P17" in lines[1] and "generate,playback" in lines[1] and day["session"].name in lines[1]
    assert session_main(["session", "list", "--json", str(day["session"])]) == 0
    assert json.loads(capsys.readouterr().out)[0]["end"] == "stop"
    started = datetime.datetime.fromisoformat(read_meta(day["session"])["started_utc"]).astimezone().date()
    assert len(list_sessions([day["session"].parent], started)) == 1
    assert list_sessions([day["session"].parent], datetime.date(2000, 1, 1)) == []
    assert cli_main(["session", "list", str(day["session"].parent), "--day", "soon"]) == 2
    assert "--day 'soon' is not a date" in capsys.readouterr().err


def test_session_report_page_with_plots_provenance_and_verdict(day, tmp_path, capsys):
    out = tmp_path / "report" / "day1"
    assert session_main(["session", "report", str(day["session"]), "--out", str(out)]) == 0
    page = (out / f"{day['session'].stem}.html").read_text()
    assert "verdict: usable" in page  # the thresholds of this rig's [report] are lax
    assert page.count("data:image/png;base64,") == 5
    for png in ("intervals", "lateness", "sync", "path", "timeline"):
        assert (out / day["session"].stem / f"{png}.png").read_bytes()[:4] == b"\x89PNG"
    for text in ("P17", "default-condition", day["trial_sha"], "Config as read", "[report]"):
        assert text in page, text
    # a stricter threshold from --config flips the verdict, and names the failed check
    strict = tmp_path / "strict.toml"
    strict.write_text("[report]\nmax_p99_lateness_ms = 0.0\n")
    assert session_main(["session", "report", str(day["session"]), "--out", str(out),
                         "--config", str(strict)]) == 0
    text = capsys.readouterr().out.splitlines()[-1]
    assert "NOT usable: " in text and re.search(r"p99 lateness [\d.]+ ms > 0 ms", text), text


def test_report_of_a_cut_off_session_renders_and_says_so(day, tmp_path, capsys):
    cut = tmp_path / "cut.sqlite"
    src = sqlite3.connect(day["session"])
    dst = sqlite3.connect(cut)
    src.backup(dst)
    src.close()
    with dst:  # what kill -9 leaves: no session_end event, no closing log_stats
        dst.execute("DELETE FROM events WHERE kind = 'session_end'")
        dst.execute("DELETE FROM meta WHERE key = 'log_stats'")
    dst.close()
    assert session_main(["session", "report", str(cut), str(day["session"]), "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "cut off" in out and (tmp_path / "r" / "index.html").exists()
    assert "session was cut off" in (tmp_path / "r" / "cut.html").read_text()
    assert list_sessions([cut])[0]["end"] == "cut off"


def test_kill_9_session_lists_and_reports_as_cut_off(tmp_path, rig_bundle, capsys):
    require_egl()
    cfg = write_config(tmp_path, rig_bundle, autostart=True)
    proc = start_daemon(cfg)
    try:
        wait_socket(tmp_path / "ctl.sock", proc)
        wait_frames(tmp_path / "ctl.sock", 60)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    (session,) = (tmp_path / "sessions").glob("*.sqlite")
    assert list_sessions([session.parent])[0]["end"] == "cut off"
    assert session_main(["session", "report", str(session), "--out", str(tmp_path / "r")]) == 0
    assert "cut off" in capsys.readouterr().out
