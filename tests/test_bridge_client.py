"""SyncClient against the simulated device: handshake, pulses and ACKs, photodiode seam, clock mapping, STOP."""

from __future__ import annotations

import time

import pytest

from controller.interfaces import SyncDevice, SyncEventSource
from firmware_bridge import messages as m
from firmware_bridge.host import SyncClient
from firmware_bridge.transports.sim import SimTransport
from helpers.bridge import accounted, run_frames, wait_for
from vpigeon.errors import DeviceError


def test_client_implements_the_rig_protocols():
    client = SyncClient("sim://")
    assert isinstance(client, SyncDevice) and isinstance(client, SyncEventSource)


def test_handshake_configures_the_device():
    cfg = m.Config(pulse_width_us=500, polarity=1, heartbeat_ms=100, host_timeout_ms=0)
    tr = SimTransport("sim://?latency_us=200")
    with SyncClient(tr, config=cfg) as client:
        assert client.info.proto_version == 1 and client.info.device_id == tr.device.params.device_id
        assert tr.device.config == cfg and tr.device.configured
        assert client.link.config_ack == m.ConfigAck(500, 1, 0, 10, 100, 0)
        assert client.clock_sync.n_samples >= 8
        assert wait_for(lambda: client.link.counters.heartbeats >= 2)
        events = client.drain_events()
        assert any(isinstance(e, m.Heartbeat) and e.status & m.STATUS_CONFIGURED for e in events)
    assert client.counters()["connects"] == 1


def test_ack_timestamps_agree_with_the_pin_edges():
    tr = SimTransport("sim://?latency_us=300&jitter_us=100&drift_ppm=40")
    with SyncClient(tr) as client:
        run_frames(client, 60)
        assert wait_for(lambda: client.acks.acked == 60)
        acks = client.drain_acks()
        pins = {p.frame_id: p for p in tr.device.pin_log}
    assert [a.frame_id for a in acks] == list(range(60))
    for a in acks:
        assert a.device_us == pins[a.frame_id].start_us  # unwrapped 64-bit device time of the leading edge
        assert pins[a.frame_id].end_us - pins[a.frame_id].start_us == 1000
        true_ns = tr.device.host_ns_at(a.device_us)
        assert abs(a.host_ns - true_ns) <= client.clock_sync.uncertainty_ns + 200_000
        assert a.rx_host_ns > true_ns  # the edge happened before its ACK arrived (the mapped time may
        # lie up to the map's uncertainty either side: 0.5 ms after rx_host_ns was seen under load)
    assert client.drain_missing() == []


def test_photodiode_edges_follow_present_after_the_display_latency():
    tr = SimTransport("sim://?display_latency_us=9000&display_jitter_us=300&latency_us=200")
    with SyncClient(tr) as client:
        presents = run_frames(client, 40, photodiode=True)
        assert wait_for(lambda: client.link.counters.photodiode_events == 40)
        edges = client.drain_photodiode()
        unc = client.clock_sync.uncertainty_ns
    assert [e.edge for e in edges] == [1, 0] * 20 and [e.count for e in edges] == list(range(1, 41))
    lat_ms = [(e.host_ns - p) / 1e6 for e, p in zip(edges, presents)]
    assert all(abs(x - 9.0) < 1.5 + unc / 1e6 for x in lat_ms), lat_ms
    assert client.counters()["photodiode_missed"] == 0


def test_close_sends_stop_and_the_device_goes_safe():
    tr = SimTransport("sim://")
    client = SyncClient(tr).open()
    run_frames(client, 5)
    client.close()
    assert tr.device.stopped and not tr.is_open
    assert client.link.stopped.is_set()
    client.close()  # idempotent


def test_protocol_version_mismatch_is_refused():
    tr = SimTransport("sim://")
    tr.device._on_hello = lambda msg, seq, a, now: tr.device._send(m.Info(2, 9, 9, 9, 1, 1, 1), now)
    with pytest.raises(DeviceError, match="protocol version 2"):
        SyncClient(tr, connect_timeout_s=0.5).open(timeout_s=1.0)


def test_no_device_is_a_clear_error_naming_the_url():
    tr = SimTransport("sim://?reconnect_ms=60000")
    tr.unplug()
    with pytest.raises(DeviceError, match="sim://"):
        SyncClient(tr).open(timeout_s=0.3)


def test_send_pulse_never_blocks_or_raises_without_a_device():
    tr = SimTransport("sim://?reconnect_ms=60000")
    tr.unplug()
    client = SyncClient(tr, queue_size=16, stale_ms=0).open(wait=False)
    try:
        for i in range(100):
            client.send_pulse(i)
        c = client.counters()
        assert c["queued_now"] == 16 and c["missing_queue_overflow"] == 84
        assert [p.frame_id for p in client.drain_missing()] == list(range(84))
    finally:
        client.close()


def test_barcode_encodes_the_pulse_count_on_the_pin():
    tr = SimTransport("sim://")
    cfg = m.Config(barcode_interval_s=1, barcode_bit_ms=2)
    with SyncClient(tr, config=cfg) as client:
        run_frames(client, 5, period_s=0.003)
        assert wait_for(lambda: any(p.frame_id == -1 for p in tr.device.pin_log), 3.0)
        time.sleep(0.05)
    bits = [p for p in tr.device.pin_log if p.frame_id == -1]
    start = bits[0]
    assert start.end_us - start.start_us == 4000  # start bit: 2 x bit time
    value = sum(1 << ((b.start_us - start.start_us - 6000) // 2000) for b in bits[1:])
    assert value == 5


def test_close_stops_the_writer_before_stop_so_no_pulse_follows_it():
    tr = SimTransport("sim://?slow_us=5000")
    client = SyncClient(tr, stale_ms=0).open()
    for i in range(40):  # far more than a 200 msg/s device takes: most are still queued at close
        client.send_pulse(i)
    client.close()
    assert tr.device.stopped and client.link.stopped.is_set()
    assert client.acks.counts["closed"] > 0
    assert accounted(client) == 40
