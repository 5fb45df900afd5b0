"""Reading a session never changes it (issue 15 item 8); the summary flags an unclean end.

Before: ``session summary`` opened the file read-write and set WAL mode, so
reading a killed session checkpointed and deleted its ``-wal``/``-shm``.
"""

from __future__ import annotations

import hashlib
import json
import signal
from pathlib import Path

import pytest

from conftest import require_egl
from controller.cli_replay import main as replay_main
from controller.cli_session import main as session_main
from controller.session_read import read_frames, summarize
from helpers.daemon import start_daemon, stop_daemon, wait_frames, wait_socket, write_config


pytestmark = pytest.mark.timing_sensitive


def _files(session: Path) -> dict[str, str]:
    """sha256 of the session file and of each of its -wal/-shm/-journal companions that exists."""
    out = {}
    for path in sorted(session.parent.glob(session.name + "*")):
        out[path.name] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def _session(tmp_path: Path) -> Path:
    (path,) = sorted((tmp_path / "sessions").glob("*.sqlite"))
    return path


def _read_everything(session: Path, tmp_path: Path, capsys) -> tuple[dict, str]:
    assert session_main(["session", "summary", str(session), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert session_main(["session", "summary", str(session)]) == 0
    text = capsys.readouterr().out
    assert session_main(["session", "export", str(session), "--csv", "--out", str(tmp_path / "f.csv")]) == 0
    assert session_main(["session", "export", str(session), "--npz", "--out", str(tmp_path / "f.npz")]) == 0
    assert replay_main(["replay", str(session)]) == 0
    capsys.readouterr()
    return summary, text


def test_reading_a_killed_session_keeps_its_wal_and_flags_the_unclean_end(tmp_path, rig_bundle, capsys):
    require_egl()
    proc = start_daemon(write_config(tmp_path, rig_bundle, autostart=True))
    try:
        wait_socket(tmp_path / "ctl.sock", proc)
        wait_frames(tmp_path / "ctl.sock", 120)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    session = _session(tmp_path)
    before = _files(session)
    assert session.name + "-wal" in before and session.name + "-shm" in before  # the writer never closed
    summary, text = _read_everything(session, tmp_path, capsys)
    after = _files(session)
    assert set(after) == set(before)  # -wal/-shm survive reading
    assert after[session.name] == before[session.name] and after[session.name + "-wal"] == before[session.name + "-wal"]
    assert summary["clean_end"] is False and summary["end_reason"] is None
    assert summary["frames"] == len(read_frames(session)["frame_id"]) > 0
    assert "NOT CLEAN" in text


def test_reading_a_clean_session_creates_nothing_and_says_it_ended_cleanly(tmp_path, rig_bundle, capsys):
    require_egl()
    proc = start_daemon(write_config(tmp_path, rig_bundle, autostart=True))
    wait_socket(tmp_path / "ctl.sock", proc)
    wait_frames(tmp_path / "ctl.sock", 60)
    rc, out = stop_daemon(proc)
    assert rc == 0, out
    session = _session(tmp_path)
    before = _files(session)
    assert list(before) == [session.name]  # closed: no -wal/-shm left
    summary, text = _read_everything(session, tmp_path, capsys)
    assert _files(session) == before  # not even an empty -wal/-shm appears
    assert summary["clean_end"] is True and summary["end_reason"] == "shutdown"
    assert "end: log closed cleanly (shutdown)" in text
    assert summarize(session)["clean_end"] is True
