"""The control command schema (controller/commands.py): every bad request is a CommandError naming the argument."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import commands
from controller.commands import (ARGS, COMMANDS, STALL_MAX_MS, CommandError, nesting_depth, parse_line,
                                 parse_request, session_file)
from controller.records import MODE_CODES
from vpigeon.errors import VPigeonError

# (request, the argument or phrase the error must name) -- issue 15's reproduced cases first
BAD = [
    ({"cmd": "stall", "ms": "abc"}, "'ms'"),
    ({"cmd": "start", "seed": "x"}, "'seed'"),
    ({"cmd": "start", "seed": -1}, "'seed'"),
    ({"cmd": "start", "seconds": "abc"}, "'seconds'"),
    ({"cmd": "mode", "mode": "generate", "seed": [1]}, "'seed'"),
    ({"cmd": "start", "seed": 2**63}, "'seed'"),
    ({"cmd": "start", "seed": 1.5}, "'seed'"),
    ({"cmd": "start", "seed": True}, "'seed'"),
    ({"cmd": "start", "seconds": 0}, "'seconds'"),
    ({"cmd": "start", "seconds": -3}, "'seconds'"),
    ({"cmd": "start", "seconds": 1e300}, "'seconds'"),
    ({"cmd": "stall", "ms": 1e9}, "'ms'"),
    ({"cmd": "stall", "ms": STALL_MAX_MS + 1}, "'ms'"),
    ({"cmd": "stall", "ms": -1}, "'ms'"),
    ({"cmd": "stall", "frame": -1}, "'frame'"),
    ({"cmd": "stall", "frame": "7"}, "'frame'"),
    ({"cmd": "mode", "mode": "fly"}, "'mode'"),
    ({"cmd": "mode", "mode": 3}, "'mode'"),
    ({"cmd": "mode", "mode": "playback", "trial": 5}, "'trial'"),
    ({"cmd": "mode", "mode": "playback", "trial": ""}, "'trial'"),
    ({"cmd": "mode", "mode": "playback", "trial": "a\0b"}, "'trial'"),
    ({"cmd": "start", "path": "/tmp/elsewhere.sqlite"}, "'path'"),
    ({"cmd": "start", "path": "../up.sqlite"}, "'path'"),
    ({"cmd": "start", "path": ".."}, "'path'"),
    ({"cmd": "mode", "mode": "hold", "sead": 3}, "'sead'"),
    ({"cmd": "stop", "now": True}, "'now'"),
    ({"cmd": "status", "x": 1}, "'x'"),
    ({"cmd": "fly"}, "unknown command"),
    ({"cmd": 5}, '"cmd"'),
    ({"mode": "hold"}, '"cmd"'),
    ([1, 2], '"cmd"'),
    ("status", '"cmd"'),
]


@pytest.mark.parametrize("request_, names", BAD, ids=[json.dumps(r)[:40] for r, _ in BAD])
def test_bad_requests_are_refused_naming_the_argument(request_, names):
    with pytest.raises(CommandError) as err:
        parse_request(request_)
    assert names in str(err.value), str(err.value)
    assert err.value.hint and isinstance(err.value, VPigeonError)


def test_good_requests_come_back_converted_with_defaults():
    assert parse_request({"cmd": "stall"}) == ("stall", {"ms": 100.0})
    assert parse_request({"cmd": "stall", "ms": 250, "frame": 40}) == ("stall", {"ms": 250.0, "frame": 40})
    assert parse_request({"cmd": "start", "mode": "generate", "seed": 2**63 - 1, "seconds": 2}) == (
        "start", {"mode": "generate", "seed": 2**63 - 1, "seconds": 2.0})
    assert parse_request({"cmd": "mode", "mode": "playback", "trial": "/data/t.npz"})[1]["trial"] == "/data/t.npz"
    assert parse_request({"cmd": "status"}) == ("status", {})
    assert parse_request({"cmd": "start", "path": "bird7.sqlite"})[1] == {"path": "bird7.sqlite"}


def test_the_schema_uses_the_one_list_of_modes():
    assert ARGS["mode"].rule.choices == tuple(MODE_CODES)
    for mode in MODE_CODES:
        assert parse_request({"cmd": "mode", "mode": mode})[1]["mode"] == mode


@pytest.mark.parametrize("line, phrase", [
    (b"[" * 1000 + b"]" * 1000, "nested"),
    (b'{"cmd": "mode", "x": [[[[[1]]]]]}', "nested"),
    (b'{"cmd": "st\xffatus"}', "UTF-8"),
    (b"\xfe\xff\x00{", "UTF-8"),
    (b'{"cmd": "stall", "ms": NaN}', "NaN"),
    (b'{"cmd": "stall", "ms": Infinity}', "Infinity"),
    (b'{"cmd": "stall", "ms": 1e999}', "'ms'"),  # parses as inf
    (b'{"cmd": "stop", "cmd": "shutdown"}', "duplicate"),
    (b'{"cmd": "stat', "bad request"),
    (b'{"cmd": "start", "seed": 1' + b"0" * 5000 + b"}", "bad request"),
])
def test_bad_lines_are_refused(line, phrase):
    with pytest.raises(CommandError, match=phrase):
        parse_line(line)


def test_nesting_depth_skips_strings_and_is_not_recursive():
    assert nesting_depth(b'{"cmd": "[[[[[[[[", "a": "\\"[[["}') == 1
    assert nesting_depth(b"[" * 200_000) == 200_000  # no RecursionError
    assert parse_line(b'{"cmd": "mode", "mode": "hold"}') == ("mode", {"mode": "hold"})


def test_session_files_stay_inside_log_dir(tmp_path):
    assert session_file(tmp_path, None, "session-1.sqlite") == tmp_path / "session-1.sqlite"
    assert session_file(tmp_path, "bird7.sqlite", "x") == tmp_path / "bird7.sqlite"
    for name in ("/etc/x.sqlite", "sub/x.sqlite", "..", ".", "a\\b"):
        with pytest.raises(CommandError, match="bare file name") as err:
            session_file(tmp_path, name, "x")
        assert str(tmp_path) in err.value.hint


def test_every_command_has_usage_and_every_argument_a_rule():
    for cmd, names in COMMANDS.items():
        assert commands.usage(cmd).startswith(f'{{"cmd": "{cmd}"')
        for name in names:
            assert ARGS[name].help and ARGS[name].rule.text


_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                     lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=6), kids,
                                                                               max_size=3), max_leaves=8)


@settings(max_examples=300, deadline=None)
@given(cmd=st.sampled_from(sorted(COMMANDS)),
       args=st.dictionaries(st.sampled_from(sorted(ARGS) + ["junk"]), _JSON, max_size=4))
def test_any_request_is_either_valid_or_a_command_error(cmd, args):
    try:
        name, out = parse_request({"cmd": cmd, **args})
    except CommandError:
        return
    assert name == cmd and set(out) <= set(COMMANDS[cmd])
    for key, value in out.items():  # what passes is of the argument's type and in range
        assert ARGS[key].rule(value) == value
        if isinstance(value, float):
            assert math.isfinite(value)


@settings(max_examples=200, deadline=None)
@given(args=st.dictionaries(st.sampled_from(["mode", "seed", "trial", "model_step"]), _JSON, max_size=4))
def test_resolve_mode_raises_only_vpigeon_errors(args):
    from helpers.loop import make_rig
    loop, *_ = make_rig()
    try:
        mode, seed, trial = loop.resolve_mode(args)
    except VPigeonError:
        return
    assert mode in MODE_CODES and 0 <= seed < 2**63


def test_resolve_mode_names_the_damaged_trial(tmp_path):
    from helpers.loop import make_rig
    loop, *_ = make_rig()
    half = tmp_path / "half.npz"
    half.write_bytes(b"PK\x03\x04" + b"\0" * 40)  # a zip header and nothing else: half copied
    for path in (half, tmp_path / "missing.npz", tmp_path):
        with pytest.raises(VPigeonError, match=str(path.name)):
            loop.resolve_mode({"mode": "playback", "trial": str(path)})
