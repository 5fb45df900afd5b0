"""The C firmware's host build (vpigeon-fw-host) behind a pty, driven by SyncClient (issue 5, item 4b).

Builds the binary with ``make -C firmware_bridge/firmware host`` (incremental)
and skips locally / fails in CI when the C toolchain is missing.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from firmware_bridge import messages as m
from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus

from helpers.bridge import LENIENT, FwHost, accounted, build_fw_host, run_frames, wait_for


@pytest.fixture(scope="module")
def fw_host_binary() -> Path:
    return build_fw_host()


@pytest.fixture
def fw(fw_host_binary, tmp_path):
    dev = FwHost(fw_host_binary, tmp_path / "edges.csv", "--photodiode-latency-us", "7000",
                 "--clock-offset-us", str(2**32 - 300_000))  # the device clock wraps 0.3 s after start
    yield dev
    dev.stop()


def test_fw_host_pulses_match_pin_edges_and_clock_wraps(fw):
    cfg = m.Config(pulse_width_us=500, heartbeat_ms=200)
    with SyncClient(fw.path, config=cfg, **LENIENT) as client:
        assert client.info.proto_version == 1
        run_frames(client, 90)  # 0.75 s at 120 Hz: crosses the 32-bit wrap
        assert wait_for(lambda: accounted(client) == 90)
        acks = client.drain_acks()
        assert wait_for(lambda: client.link.counters.heartbeats >= 2)
        c = client.counters()
    assert fw.stop() == 0
    assert [a.frame_id for a in acks] == list(range(90)) and c["acked"] == 90
    assert acks[-1].device_us > 2**32 > acks[0].device_us  # unwrapped across the wrap
    edges = fw.edges()
    rising = [t for t, level in edges if level == 1]
    falling = [t for t, level in edges if level == 0]
    assert [a.device_us % 2**32 for a in acks] == rising[:90]  # ACK time == the timer's leading edge
    assert all((f - r) % 2**32 == 500 for r, f in zip(rising, falling))
    assert edges[-1][1] == 0  # STOP on close: output idle
    assert c["crc_errors"] == c["malformed_bad_length"] == c["malformed_unknown_type"] == 0
    host_ns = [a.host_ns for a in acks]
    assert all(b > a for a, b in zip(host_ns, host_ns[1:]))  # mapping continuous over the wrap


def test_fw_host_heartbeat_counts_each_edge_it_acknowledged(fw):
    """The count the host settles lost reports from (HEARTBEAT.pulses) is the firmware's count of ACK_MASKs."""
    cfg = m.Config(pulse_width_us=500, heartbeat_ms=100)
    with SyncClient(fw.path, config=cfg, **LENIENT) as client:
        assert wait_for(lambda: client.link.counters.heartbeats >= 2)
        run_frames(client, 120)
        assert wait_for(lambda: accounted(client) == 120)
        beats = client.link.counters.heartbeats
        assert wait_for(lambda: client.link.counters.heartbeats >= beats + 2)
        last, c = client.link.last_heartbeat, client.counters()
        offset = client.link.ledger.count_offset
    assert fw.stop() == 0
    rising = [t for t, level in fw.edges() if level == 1]
    # a fresh boot: every edge, and only those, counted (on a loaded machine a pulse may not go out at all)
    assert last.pulses == len(rising) == c["acked"] + c["missing_fired"] > 100
    assert offset == 0 and c["edge_count_mismatches"] == 0 and c["edges_unattributed"] == 0


def test_fw_host_photodiode_and_clock_sync(fw):
    with SyncClient(fw.path, **LENIENT) as client:
        run_frames(client, 40)
        assert wait_for(lambda: client.link.counters.photodiode_events >= 40)
        acks = {a.frame_id: a for a in client.drain_acks()}
        pds = client.drain_photodiode()
        unc_us = client.clock_sync.uncertainty_ns / 1e3
        rtt_us = client.clock_sync.min_rtt_ns / 1e3
    assert 0 < rtt_us < 20_000 and unc_us < 20_000
    # the host build's simulated display: an edge 7 ms after each pulse's leading edge
    delays = sorted(p.device_us - a.device_us for p, a in zip(pds, acks.values()))
    assert delays[len(delays) // 2] == 7000


def test_fw_host_killed_mid_run_is_counted_and_the_loop_continues(fw):
    client = SyncClient(fw.path, **LENIENT).open()
    try:
        run_frames(client, 20)
        fw.proc.kill()
        run_frames(client, 40, first=20)  # send_pulse never raises while the device is gone
        assert wait_for(lambda: client.counters()["disconnects"] == 1)
        assert wait_for(lambda: accounted(client) == 60)
        missing = client.drain_missing()
    finally:
        client.close()
    c = client.counters()
    not_sent = c["pulses_disconnected"] + c["pulses_would_block"]
    assert len(missing) + not_sent >= 35 and all(p.frame_id >= 15 for p in missing)
    assert {p.status for p in missing} <= {PulseStatus.DISCONNECTED, PulseStatus.NO_ACK, PulseStatus.LINK_TIMEOUT}
