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
    # issue 15 item 7: non-finite, out of range, wrong type
    ({"arena": {"center_mm": [float("nan"), 0.0]}}, "arena.center_mm"),
    ({"arena": {"center_mm": [0.0, float("inf")]}}, "arena.center_mm"),
    ({"arena": {"radius_mm": float("inf")}}, "arena.radius_mm"),
    ({"arena": {"radius_mm": -5.0}}, "arena.radius_mm"),
    ({"arena": {"size_mm": [-1200.0, 800.0]}}, "arena.size_mm"),
    ({"arena": {"margin_mm": float("nan")}}, "arena.margin_mm"),
    ({"arena": {"max_turn_deg_per_s": float("inf")}}, "arena.max_turn_deg_per_s"),
    ({"display": {"refresh_hz": float("inf")}}, "display.refresh_hz"),
    ({"display": {"refresh_hz": float("nan")}}, "display.refresh_hz"),
    ({"display": {"width_px": -96}}, "display.width_px"),
    ({"display": {"monitor": 1}}, "display.monitor"),
    ({"render": {"background": [0.5, float("nan"), 0.5]}}, "render.background"),
    ({"render": {"samples": 3}}, "render.samples"),
    ({"model": {"fps": float("inf")}}, "model.fps"),
    ({"model": {"threads": True}}, "model.threads"),
    ({"sync": {"display_latency_ms": float("inf")}}, "sync.display_latency_ms"),
    ({"sync": {"url": ""}}, "sync.url"),
    ({"session": {"seed": -1}}, "session.seed"),
    ({"session": {"seed": 2**63}}, "session.seed"),
    ({"session": {"seed": 1.0}}, "session.seed"),
    ({"session": {"log_dir": 5}}, "session.log_dir"),
    ({"session": {"trial": "a\0b"}}, "session.trial"),
    ({"realtime": {"mlockall": "false"}}, "realtime.mlockall"),
    ({"realtime": {"gc_freeze": 1}}, "realtime.gc_freeze"),
    ({"realtime": {"cpu": -2}}, "realtime.cpu"),
    ({"calibration": {"allow_mismatch": "yes"}}, "calibration.allow_mismatch"),
])
def test_errors_name_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        config.from_dict(table)
    assert key in str(err.value)
    assert err.value.hint


def test_every_default_passes_its_own_rule():
    cfg = config.from_dict({})
    for section in config._SECTIONS:
        for key, value in vars(getattr(cfg, section)).items():
            rule = config.RULES.get(f"{section}.{key}")
            if rule is not None:
                assert rule(list(value) if isinstance(value, tuple) else value) == value, (section, key)


def test_non_utf8_and_unreadable_files_are_config_errors(tmp_path):
    latin = tmp_path / "latin1.toml"
    latin.write_bytes('[display]\nmonitor = "\u00e9cran"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match="latin1.toml: not UTF-8") as err:
        config.load(latin)
    assert "UTF-8" in err.value.hint
    with pytest.raises(ConfigError, match="cannot read"):
        config.load(tmp_path)  # a directory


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
