"""Provenance facts (hashes, commit, display identity), session labels, and the daemon's start-up block."""

from __future__ import annotations

import logging
import shutil
import subprocess
from pathlib import Path

import pytest

from controller import config, provenance
from controller.render.window import MonitorInfo
from controller.session_factory import session_labels
from controller.startup_report import describe_rig, format_report, report_startup
from vpigeon.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_bundle_digest_is_one_hash_of_every_file(tmp_path):
    (tmp_path / "a.onnx").write_bytes(b"a")
    (tmp_path / "b.json").write_bytes(b"b")
    h = provenance.bundle_hashes(tmp_path)
    assert set(h) == {"a.onnx", "b.json"}
    d = provenance.bundle_digest(h)
    (tmp_path / "b.json").write_bytes(b"B")
    assert provenance.bundle_digest(provenance.bundle_hashes(tmp_path)) != d
    assert provenance.bundle_digest(dict(reversed(list(h.items())))) == d  # order does not matter


def test_git_commit_of_the_checkout_and_none_without_git(monkeypatch, tmp_path):
    assert provenance.software()["vpigeon"]
    provenance.git_commit.cache_clear()
    try:
        if shutil.which("git") and subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"],
                                                  capture_output=True).returncode == 0:
            got = provenance.git_commit()
            assert len(got["commit"]) == 40 and isinstance(got["dirty"], bool)
        provenance.git_commit.cache_clear()
        monkeypatch.setattr(provenance, "_SOURCE_DIR", tmp_path)  # not a checkout
        assert provenance.git_commit() is None
        provenance.git_commit.cache_clear()
        monkeypatch.setenv("PATH", str(tmp_path))  # no git at all
        assert provenance.git_commit() is None
    finally:
        provenance.git_commit.cache_clear()  # (nothing calls it again before monkeypatch undoes PATH)


def test_display_identity_of_a_window_and_a_headless_target():
    class Target:  # what display_identity reads: size_px and monitor (a WindowTarget has both)
        size_px = (1920, 1080)
        monitor = MonitorInfo(1, "DELL P2419H", (1920, 1080), 120, (527, 296), (1920, 0))

    d = provenance.display_identity(Target())
    assert d["monitor"] == "DELL P2419H" and d["size_px"] == [1920, 1080]
    assert d["monitor_refresh_hz"] == 120 and d["monitor_physical_size_mm"] == [527, 296]

    class Headless:
        size_px = (96, 64)

    assert provenance.display_identity(Headless()) == {"target": "Headless", "size_px": [96, 64],
                                                      "monitor": "headless"}


def test_session_labels_from_the_request_else_the_config():
    cfg = config.from_dict({"session": {"subject": "P1", "condition": "c"}}).session
    assert session_labels({"subject": "P9"}, cfg) == {"subject": "P9", "condition": "c", "notes": ""}
    assert session_labels({"notes": "two\nlines"}, cfg)["notes"] == "two\nlines"
    with pytest.raises(ConfigError, match="subject"):
        session_labels({"subject": "a\nb"}, cfg)
    with pytest.raises(ConfigError, match="condition"):
        session_labels({"condition": 3}, cfg)
    with pytest.raises(ConfigError, match="notes"):
        session_labels({"notes": "x" * 10_001}, cfg)


def test_startup_block_names_what_runs(tmp_path, caplog):
    cfg_path = tmp_path / "rig.toml"
    cfg_path.write_text('[sync]\nurl = "sim://"\n[session]\nlog_dir = "s"\nautostart = false\n')
    cfg = config.load(cfg_path)
    facts = describe_rig(cfg, calibration={"file": "cal.json", "sha256": "ab" * 32})
    lines = format_report(facts)
    text = "\n".join(lines)
    assert lines[0].startswith("vpigeon ") and lines[0].endswith("starting")
    assert f"config:      {cfg_path.resolve()} (sha256 " in text
    assert f"bundle:      {config.DEFAULT_BUNDLE}" in text and "calibration: cal.json (sha256 abababab" in text
    assert "sync device: sim://" in text and "waiting for `vpigeon ctl start`" in text
    with caplog.at_level(logging.INFO, logger="controller.startup_report"):
        assert report_startup(cfg, calibration=facts["calibration"])["control_socket"] == str(cfg.control.socket)
    assert [r.getMessage() for r in caplog.records] == format_report(facts)
