"""The control server's limits, on a real RigLoop (fake clock) whose commands a test thread applies."""

from __future__ import annotations

import json
import socket
import threading
import time

import pytest

from controller.control import ControlServer, request
from helpers.loop import make_rig
from vpigeon.errors import VPigeonError


pytestmark = pytest.mark.timing_sensitive


class Applier:
    """Applies the loop's queued commands every few ms, the way RigLoop.run does between slots."""

    def __init__(self, loop):
        self.loop, self.paused = loop, False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(0.005):
            if not self.paused:
                self.loop.apply_commands()

    def close(self):
        self._stop.set()
        self._thread.join()


@pytest.fixture
def served(tmp_path):
    loop, *_ = make_rig()
    server = ControlServer(tmp_path / "ctl.sock", loop, reply_timeout_s=5.0, max_clients=4,
                           max_line_bytes=4096, idle_timeout_s=30.0).start()
    applier = Applier(loop)
    yield server, loop, applier
    applier.close()
    server.close()


class Conn:
    """A client connection with a line reader."""

    def __init__(self, server):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(10)
        self.sock.connect(str(server.path))
        self.fh = self.sock.makefile("rb")

    def sendall(self, data: bytes) -> None:
        self.sock.sendall(data)

    def reply(self) -> dict | None:
        line = self.fh.readline()
        return json.loads(line) if line else None

    def closed_by_server(self) -> bool:
        return self.fh.read(1) == b""

    def close(self) -> None:
        self.fh.close()
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def connect(server) -> Conn:
    return Conn(server)


def wait_until(cond, timeout_s=10.0):
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


def test_request_client_and_loop_commands_round_trip(served):
    server, loop, _ = served
    assert request(server.path, "status")["state"] == "idle"
    assert request(server.path, "start", mode="hold", seed=3)["ok"]
    assert loop.state == "running" and loop.run_.engine.mode == 2
    reply = request(server.path, "stall", ms="abc")
    assert not reply["ok"] and "'ms'" in reply["error"] and reply["hint"]
    assert loop.run_.stall_at == -1  # nothing reached the loop
    assert request(server.path, "stall", ms=20)["stall_ms"] == 20.0


def test_one_connection_many_requests_answered_in_order(served):
    server, *_ = served
    with connect(server) as s:
        s.sendall(b'{"cmd": "status"}\n\n{"cmd": "start", "seed": "x"}\n{"cmd": "start"}\n'
                  b'{"cmd": "mode", "mode": "blank"}\n{"cmd": "status"}\n')
        replies = [s.reply() for _ in range(5)]
    assert replies[0]["state"] == "idle"
    assert not replies[1]["ok"] and "'seed'" in replies[1]["error"]
    assert replies[2]["ok"] and replies[2]["state"] == "running"
    assert replies[3]["ok"] and replies[3]["mode"] == "blank"
    assert replies[4]["state"] == "running" and replies[4]["mode"] == "blank"


def test_a_line_over_the_limit_is_refused_and_the_connection_closed(served):
    server, *_ = served
    with connect(server) as s:
        s.sendall(b'{"cmd": "status", "pad": "' + b"x" * 20_000)  # no newline, 5x the limit
        reply = s.reply()
        assert not reply["ok"] and "longer than 4096 bytes" in reply["error"]
        assert s.closed_by_server()
    assert request(server.path, "status")["ok"]  # the server goes on


def test_bad_bytes_and_deep_nesting_get_error_replies_on_a_live_connection(served):
    server, *_ = served
    with connect(server) as s:
        for line, phrase in [(b"\xff\xfe\xfd", "UTF-8"), (b"[" * 3000, "nested"), (b"{nope", "bad request"),
                             (b'{"cmd": "stall", "ms": NaN}', "NaN")]:
            s.sendall(line + b"\n")
            reply = s.reply()
            assert not reply["ok"] and phrase in reply["error"], reply
        s.sendall(b'{"cmd": "status"}\n')
        assert s.reply()["ok"]


def test_clients_are_bounded_and_served_by_one_thread(served):
    server, *_ = served
    threads = threading.active_count()
    held = [connect(server) for _ in range(4)]
    assert wait_until(lambda: server.clients == 4)
    for _ in range(20):  # each extra client is told and closed
        with connect(server) as extra:
            reply = extra.reply()
            assert not reply["ok"] and "too many control clients" in reply["error"]
            assert extra.closed_by_server()
    assert threading.active_count() == threads
    for s in held:
        s.sendall(b'{"cmd": "status"}\n')
        assert s.reply()["ok"]
    held.pop().close()
    assert wait_until(lambda: server.clients == 3)
    assert request(server.path, "status")["ok"]
    for s in held:
        s.close()


def test_a_slow_loop_times_out_one_client_while_others_are_answered(tmp_path):
    loop, *_ = make_rig()  # nobody applies its commands
    server = ControlServer(tmp_path / "ctl.sock", loop, reply_timeout_s=0.3).start()
    try:
        with connect(server) as waiting:
            waiting.sendall(b'{"cmd": "start"}\n')
            assert request(server.path, "status")["state"] == "idle"  # not blocked by the pending start
            reply = waiting.reply()
            assert not reply["ok"] and "did not apply" in reply["error"]
            loop.apply_commands()  # the late reply to the timed-out request is dropped
            waiting.sendall(b'{"cmd": "status"}\n')
            assert waiting.reply()["state"] == "running"
    finally:
        server.close()


def test_half_closed_client_still_gets_its_reply(served):
    server, *_ = served
    with connect(server) as s:
        s.sendall(b'{"cmd": "start", "mode": "hold"}\n')
        s.sock.shutdown(socket.SHUT_WR)
        assert s.reply()["state"] == "running"
        assert s.closed_by_server()


def test_idle_clients_are_closed(tmp_path):
    loop, *_ = make_rig()
    server = ControlServer(tmp_path / "ctl.sock", loop, idle_timeout_s=0.2).start()
    try:
        with connect(server) as s:
            assert s.closed_by_server()  # after 0.2 s of silence
        assert wait_until(lambda: server.clients == 0)
    finally:
        server.close()


def test_socket_file_lifecycle(tmp_path):
    loop, *_ = make_rig()
    path = tmp_path / "ctl.sock"
    path.write_text("stale")  # a left-over file is replaced
    server = ControlServer(path, loop).start()
    try:
        assert path.is_socket()
        with pytest.raises(VPigeonError, match="another vpigeon daemon"):
            ControlServer(path, loop)
    finally:
        server.close()
    assert not path.exists()
