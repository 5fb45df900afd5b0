"""benchmarks/bridge_pty.py: the simavr UART-log parser, and a tiny run so the benchmark does not rot."""

from __future__ import annotations

import json

from benchmarks import bridge_pty
from conftest import in_ci
from firmware_bridge import messages as m


def _log_lines(direction: str, start_cycle: int, wire: bytes, cycles_per_byte: int = 320) -> list[str]:
    return [f"{start_cycle + i * cycles_per_byte},{direction},{b}" for i, b in enumerate(wire)]


def test_uart_log_round_trips_in_simulated_time(tmp_path):
    ping, pong = m.encode(m.Ping(7), 1), m.encode(m.Pong(7, 10, 12), 1)
    pulse, ack = m.encode(m.Pulse(42, 0), 2), m.encode(m.Ack(42, 99), 2)
    lines = (_log_lines("rx", 1000, ping) + _log_lines("tx", 5000, pong)
             + _log_lines("rx", 20000, pulse) + ["20100,tx,7", "20200,tx,0"]  # a garbage tx frame in between
             + _log_lines("tx", 24000, ack))
    log = tmp_path / "uart.csv"
    log.write_text("\n".join(lines) + "\n")
    res = bridge_pty.simavr_simulated_round_trips(log)
    pong_last = 5000 + (len(pong) - 1) * 320
    ack_last = 24000 + (len(ack) - 1) * 320
    assert res["ping_rtt_us"]["n"] == 1 and res["ping_rtt_us"]["p50"] == (pong_last - 1000) / 16
    assert res["pulse_ack_us"]["p50"] == (ack_last - 20000) / 16


def test_benchmark_main_runs_and_reports_every_target(capsys):
    args = ["bridge_pty", "--pings", "5", "--pulses", "5", "--calls", "2000", "--edge-frames", "24", "--json"]
    assert bridge_pty.main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["targets"]) == {"fw-host-pty", "fw-simavr-pty", "sim-pty", "sim"}
    for name, t in res["targets"].items():
        if "skipped" in t:  # only the firmware targets, and only without a toolchain (never in CI)
            assert name.startswith("fw-") and not in_ci(), t["skipped"]
            continue
        # a pulse the device could not start within its deadline is refused (LATE), not acked late
        assert t["ping_rtt_us"]["n"] == 5 and t["pulse_ack_us"]["n"] + sum(t["missing"].values()) == 5, name
        assert set(t["missing"]) <= {"late"}, t["missing"]
    assert res["targets"]["fw-simavr-pty"].get("simulated", {"ping_rtt_us": {"n": 5}})["ping_rtt_us"]["n"] >= 5
    assert res["send_pulse_cpu_ns"]["connected"] > 0 and res["send_pulse_cpu_ns"]["no_device"] > 0
    if "skipped" in res["pulse_to_edge"]:
        assert not in_ci(), res["pulse_to_edge"]["skipped"]
        return
    run = res["pulse_edge_run"]
    assert run["frames"] == 24 and run["sent"] == 24 and run["acked"] + sum(run["missing"].values()) == 24
    assert set(run["missing"]) <= {"late"}, run["missing"]
    # every ACK is an edge in the device's own log, and every edge was ACKed
    assert run["rising_edges"] == run["acked"] == res["pulse_to_edge"]["n"] and run["acks_without_edge"] == 0
    for key in ("pulse_to_edge", "pulse_to_edge_ack", "send_pulse_call"):
        s = res[key]
        assert s["min_us"] <= s["median_us"] <= s["p99_us"] <= s["p99_9_us"] <= s["max_us"], key
    assert res["pulse_to_edge"]["min_us"] > 0  # the exact clock: every edge after its call
    assert len(run["loadavg_before"]) == 3
