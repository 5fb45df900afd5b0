"""Issue 15 item 1 and 6 end to end: no control command can crash the running daemon.

One real daemon (``vpigeon run``, headless, sim://) gets every malformed
command the issue reproduced, and the socket abuse (a multi-MB line, many
idle clients, deep nesting, bad bytes); after each, ``status`` answers, the
session is still running in its previous mode and its frames keep increasing.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np
import pytest

from conftest import require_egl
from controller.control import request
from helpers.daemon import start_daemon, stop_daemon, wait_frames, wait_socket, write_config


pytestmark = pytest.mark.timing_sensitive


def _trials(tmp: Path) -> dict[str, Path]:
    from model_export import container
    from model_export.synth import synthesize
    good = tmp / "good.npz"
    container.save(good, synthesize(240, seed=3).data)
    half = tmp / "half.npz"  # a half-copied file: zipfile.BadZipFile before the fix
    half.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with np.load(good) as z:
        fields = dict(z)
    fields["fps"] = np.array([120.0, 60.0])  # fps as an array: TypeError before the fix
    fps_array = tmp / "fps_array.npz"
    np.savez(fps_array, **fields)
    return {"good": good, "half": half, "fps_array": fps_array}


def _proc_status(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def _raw(sock: Path, line: bytes) -> dict:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(15)
        s.connect(str(sock))
        s.sendall(line + b"\n")
        with s.makefile("rb") as fh:
            return json.loads(fh.readline())


@pytest.fixture(scope="module")
def daemon(tmp_path_factory, rig_bundle):
    require_egl()
    tmp = tmp_path_factory.mktemp("bad-commands")
    cfg = write_config(tmp, rig_bundle)
    proc = start_daemon(cfg)
    sock = tmp / "ctl.sock"
    try:
        wait_socket(sock, proc)
        yield proc, sock, tmp, _trials(tmp)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


IDLE_CASES = [  # refused while idle: the daemon stays idle
    ({"seed": "x"}, "'seed'"),
    ({"seed": -1}, "'seed'"),
    ({"seconds": "abc"}, "'seconds'"),
    ({"seconds": float("inf")}, "bad request"),  # json.dumps writes Infinity
    ({"mode": "fly"}, "'mode'"),
    ({"path": "/tmp/elsewhere.sqlite"}, "bare file name"),
    ({"path": "../up.sqlite"}, "bare file name"),
    ({"colour": "red"}, "'colour'"),
]


def test_bad_start_commands_leave_the_daemon_idle(daemon):
    proc, sock, tmp, _ = daemon
    for args, phrase in IDLE_CASES:
        reply = request(sock, "start", **args)
        assert not reply["ok"] and phrase in reply["error"] and reply["hint"], (args, reply)
        assert proc.poll() is None, args
        assert request(sock, "status")["state"] == "idle"
    assert not (tmp / "up.sqlite").exists() and not Path("/tmp/elsewhere.sqlite").exists()


def test_bad_commands_leave_the_session_running_in_its_mode(daemon):
    proc, sock, tmp, trials = daemon
    started = request(sock, "start", mode="generate", seed=7, path="bad-commands.sqlite")
    assert started["ok"] and started["session"] == str(tmp / "sessions" / "bad-commands.sqlite")
    cases = [
        ({"cmd": "stall", "ms": "abc"}, "'ms'"),
        ({"cmd": "stall", "ms": 1e9}, "'ms'"),
        ({"cmd": "stall", "frame": -5}, "'frame'"),
        ({"cmd": "mode", "mode": "generate", "seed": [1]}, "'seed'"),
        ({"cmd": "mode", "mode": "playback", "trial": str(trials["half"])}, "half.npz"),
        ({"cmd": "mode", "mode": "playback", "trial": str(trials["fps_array"])}, "'fps'"),
        ({"cmd": "mode", "mode": "playback", "trial": str(tmp / "missing.npz")}, "missing.npz"),
        ({"cmd": "mode", "mode": "playback"}, "trial"),
        ({"cmd": "start"}, "not allowed in state 'running'"),
        ({"cmd": "status", "verbose": True}, "'verbose'"),
    ]
    frame = wait_frames(sock, 20)["frame"]
    for req, phrase in cases:
        reply = _raw(sock, json.dumps(req).encode())
        assert not reply["ok"] and phrase in reply["error"], (req, reply)
        assert reply.get("hint") or req["cmd"] == "start", reply  # the loop's state refusal has no hint yet
        assert proc.poll() is None, req
        st = wait_frames(sock, frame + 5)  # the session goes on
        assert st["state"] == "running" and st["mode"] == "generate", (req, st)
        frame = st["frame"]
    assert request(sock, "mode", mode="playback", trial=str(trials["good"]))["ok"]  # a good one still works
    assert wait_frames(sock, frame + 5)["mode"] == "playback"


def test_socket_abuse_is_bounded_and_answered(daemon):
    proc, sock, *_ = daemon
    frame = wait_frames(sock, 1)["frame"]
    for line, phrase in [(b"[" * 5000, "nested"), (b'{"cmd": "st\xff\xfeatus"}', "UTF-8"),
                         (b'{"cmd": "stall", "ms": NaN}', "NaN"), (b"not json", "bad request")]:
        reply = _raw(sock, line)
        assert not reply["ok"] and phrase in reply["error"], (line[:20], reply)
    rss_kb = _proc_status(proc.pid, "VmRSS")
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:  # 32 MB without a newline
        s.settimeout(15)
        s.connect(str(sock))
        block, sent = b"x" * (1 << 20), 0
        try:
            for _ in range(32):
                s.sendall(block)
                sent += len(block)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server closed the connection after the limit
        with s.makefile("rb") as fh:
            reply = json.loads(fh.readline())
    assert not reply["ok"] and "longer than 65536 bytes" in reply["error"]
    assert _proc_status(proc.pid, "VmRSS") - rss_kb < 8 * 1024  # far below the 32 MB offered
    threads = _proc_status(proc.pid, "Threads")
    idle = []
    for _ in range(60):  # idle clients: 16 served, the rest told and closed; no thread each
        c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        c.settimeout(15)
        c.connect(str(sock))
        idle.append(c)
    refused = 0
    for c in idle[16:]:  # every one was accepted (and refused) by now
        with c.makefile("rb") as fh:
            refused += "too many control clients" in json.loads(fh.readline())["error"]
    assert refused == len(idle) - 16
    assert _proc_status(proc.pid, "Threads") <= threads  # 16 clients held open, no thread each
    for c in idle:
        c.close()
    st = wait_frames(sock, frame + 5)
    assert st["state"] == "running" and proc.poll() is None


def test_the_daemon_still_shuts_down_cleanly(daemon):
    proc, sock, tmp, _ = daemon
    assert request(sock, "stop")["ok"]
    rc, out = stop_daemon(proc)
    assert rc == 0, out
    assert "Traceback" not in out, out
