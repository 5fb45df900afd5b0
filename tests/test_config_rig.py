"""Rig config: the shipped example loads, defaults, and every error names its key."""

from pathlib import Path

import pytest

from controller import config
from vpigeon.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "example-rig.toml"


def test_example_config_loads_and_resolves_defaults():
    cfg = config.load(EXAMPLE)
    assert cfg.display.refresh_hz == 120.0
    assert cfg.model.bundle == config.DEFAULT_BUNDLE  # "" means the bundled default
    assert cfg.sync.url == "sim://"
    assert cfg.session.trial is None and cfg.calibration.file is None
    assert cfg.control.socket == Path("/run/vpigeon/control.sock")


def test_config_is_frozen():
    cfg = config.from_dict({})
    with pytest.raises(Exception):
        cfg.display.refresh_hz = 60.0


def test_relative_paths_resolve_against_the_file(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text('[session]\nlog_dir = "logs"\n[control]\nsocket = "c.sock"\n')
    cfg = config.load(p)
    assert cfg.session.log_dir == tmp_path / "logs" and cfg.control.socket == tmp_path / "c.sock"


@pytest.mark.parametrize("table, key", [
    ({"display": {"refresh_hz": "fast"}}, "display.refresh_hz"),
    ({"display": {"refresh_hz": 0}}, "display.refresh_hz"),
    ({"display": {"width_px": 10.5}}, "display.width_px"),
    ({"display": {"target": "vr"}}, "display.target"),
    ({"display": {"refresh": 120}}, "display.refresh"),
    ({"render": {"background": [1, 2]}}, "render.background"),
    ({"session": {"flush_interval_s": 2.0}}, "session.flush_interval_s"),
    ({"session": {"mode": "fly"}}, "session.mode"),
    ({"session": {"autostart": "yes"}}, "session.autostart"),
    ({"arena": {"shape": "hexagon"}}, "arena.shape"),
    ({"loop": {"drop_threshold": 1.5}}, "loop.drop_threshold"),
    ({"realtime": {"fifo_priority": 100}}, "realtime.fifo_priority"),
    ({"sync": {"url": "com3"}}, "sync.url"),
    ({"displays": {}}, "displays"),
    ({"display": 5}, "display"),
])
def test_errors_name_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        config.from_dict(table)
    assert key in str(err.value)
    assert err.value.hint


def test_calibration_table_stays_open():
    cfg = config.from_dict({"calibration": {"file": "/x/cal.toml", "monitor_name": "DP-1", "gamma": 2.2}})
    assert cfg.calibration.file == Path("/x/cal.toml")
    assert cfg.calibration.extra == {"monitor_name": "DP-1", "gamma": 2.2}


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[display\nrefresh_hz = 1")
    with pytest.raises(ConfigError, match="bad.toml"):
        config.load(bad)
    with pytest.raises(ConfigError, match="not found"):
        config.load(tmp_path / "none.toml")


def test_resolved_config_is_json_ready():
    import json
    d = config.from_dict({"arena": {"radius_mm": 500}}).as_dict()
    assert json.loads(json.dumps(d))["arena"]["radius_mm"] == 500.0
