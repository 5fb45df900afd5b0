"""The daemon on the bundled paper-size default model: a short session replays bit for bit."""

from __future__ import annotations

import pytest

from controller import config
from controller.config import DEFAULT_BUNDLE
from controller.daemon import Daemon
from controller.replay import replay
from controller.session_read import read_frames, read_meta
from conftest import require_egl
from helpers.daemon import write_config


@pytest.mark.skipif(not (DEFAULT_BUNDLE / "bundle.json").is_file(),
                    reason="controller/default_bundle/ is not built (vpigeon export, docs/bundle.md)")
def test_default_bundle_session_replays_bit_for_bit(tmp_path):
    require_egl()
    cfg = config.load(write_config(tmp_path, DEFAULT_BUNDLE))
    assert Daemon(cfg, seconds=1.0, environ={}).run() == 0
    (session,) = sorted((tmp_path / "sessions").glob("*.sqlite"))
    assert len(read_frames(session)["frame_id"]) == 120
    assert read_meta(session)["bundle_hashes"]["bundle.json"]
    result = replay(session)
    assert result.ok, result
