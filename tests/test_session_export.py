"""`vpigeon session export` (CSV, NPZ, NWB) and its output paths; `session summary` of a folder."""

from __future__ import annotations

import importlib.util
import logging

import numpy as np
import pytest

from conftest import require
from controller import config
from controller.daemon import Daemon
from controller.session_read import read_frames, read_meta
from vpigeon.cli import main as cli_main
from conftest import require_egl
from helpers.daemon import write_config


@pytest.fixture(scope="module")
def session(tmp_path_factory, rig_bundle):
    """One short real session (the daemon in-process, 1 s) with labels."""
    require_egl()
    tmp = tmp_path_factory.mktemp("export")
    cfg_path = write_config(tmp, rig_bundle)
    cfg_path.write_text(cfg_path.read_text().replace("seed = 5", 'seed = 5\nsubject = "P3"\nnotes = "n"'))
    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.DEBUG)
    handler.emit = records.append
    root = logging.getLogger()
    old_level = root.level
    root.addHandler(handler)
    root.setLevel(logging.DEBUG)
    try:
        Daemon(config.load(cfg_path), seconds=1.0, environ={}).run()
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)
    (path,) = (tmp / "sessions").glob("*.sqlite")
    LOGGED[path] = records
    return path


LOGGED: dict = {}


def test_no_per_frame_logging_even_at_debug(session):
    records = LOGGED[session]
    frames = len(read_frames(session)["frame_id"])
    assert frames >= 100
    assert 5 < len(records) < 40, [r.getMessage() for r in records]
    assert not any("frame" in r.getMessage() and r.name.startswith("controller.loop") for r in records)


def test_nwb_export_reads_back_with_pynwb(session, tmp_path):
    require("pynwb", importlib.util.find_spec("pynwb") is not None, "pip install 'vpigeon[nwb]'")
    from pynwb import NWBHDF5IO
    out = tmp_path / "nested" / "s.nwb"
    assert cli_main(["session", "export", str(session), "--nwb", "--out", str(out)]) == 0
    f, meta = read_frames(session), read_meta(session)
    shown = (f["dropped"] == 0) & (f["presented_ns"] >= 0)
    t_shown = (f["presented_ns"][shown] - meta["t0_ns"]) / 1e9
    with NWBHDF5IO(str(out), "r") as io:
        nwb = io.read()
        assert nwb.subject.subject_id == "P3" and nwb.notes == "n"
        frames = nwb.acquisition["presented_frames"]
        np.testing.assert_array_equal(frames.data[:], f["frame_id"][shown])
        np.testing.assert_allclose(frames.timestamps[:], t_shown)
        pulses = nwb.acquisition["sync_pulses"]
        assert len(pulses.data) == int((shown & (f["pulse_ns"] >= 0)).sum())
        pd = nwb.acquisition["photodiode_edges"]
        assert len(pd.data) == int((f["photodiode_host_ns"] >= 0).sum()) > 0
        body = nwb.processing["behavior"]["Position"]["body"]
        np.testing.assert_array_equal(body.data[:], f["world_pos_mm"][shown, 0, :])
        assert body.conversion == pytest.approx(1e-3) and body.unit == "meters"
        pose = nwb.processing["behavior"]["pose_24dof"]
        np.testing.assert_array_equal(pose.data[:], f["pose"][shown])
        assert list(nwb.epochs.to_dataframe()["tags"].iloc[0]) == ["generate"]


def test_nwb_without_pynwb_is_an_error_with_the_install_hint(session, tmp_path, monkeypatch, capsys):
    import builtins
    real_import = builtins.__import__

    def no_pynwb(name, *args, **kw):
        if name == "pynwb" or name.startswith("pynwb."):
            raise ImportError("No module named 'pynwb'")
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_pynwb)
    assert cli_main(["session", "export", str(session), "--nwb", "--out", str(tmp_path / "x.nwb")]) == 2
    err = capsys.readouterr().err
    assert "error: NWB export needs pynwb" in err and "pip install 'vpigeon[nwb]'" in err


def test_csv_export_creates_missing_folders(session, tmp_path, capsys):
    out = tmp_path / "missing" / "dir" / "x.csv"
    assert cli_main(["session", "export", str(session), "--csv", "--out", str(out)]) == 0
    assert out.read_text().startswith("frame_id,")
    assert f"wrote {out}" in capsys.readouterr().out


@pytest.mark.parametrize("bad", ["file-in-the-way", "folder"])
def test_export_to_an_unusable_path_is_an_error_before_any_work(session, tmp_path, capsys, bad):
    blocker = tmp_path / "blocker"
    if bad == "folder":
        blocker.mkdir()
        out = blocker
    else:
        blocker.write_text("x")
        out = blocker / "x.csv"
    assert cli_main(["session", "export", str(session), "--csv", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "error: " in err and str(blocker) in err and "hint: " in err and "Traceback" not in err


def test_summary_of_a_folder_points_to_session_list(session, capsys):
    assert cli_main(["session", "summary", str(session.parent)]) == 2
    err = capsys.readouterr().err
    assert "is a folder, not a session file" in err and "vpigeon session list" in err


def test_report_and_list_of_a_missing_path_are_errors(tmp_path, capsys):
    assert cli_main(["session", "list", str(tmp_path / "nope")]) == 2
    assert "no such session file or folder" in capsys.readouterr().err
    assert cli_main(["session", "report", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "no session files" in capsys.readouterr().err
