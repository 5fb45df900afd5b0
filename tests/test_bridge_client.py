"""SyncClient against the simulated device: handshake, pulses and ACKs, photodiode seam, clock mapping, STOP."""

from __future__ import annotations

import time

import pytest

from controller.interfaces import SyncDevice, SyncEventSource
from firmware_bridge import messages as m
from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus
from firmware_bridge.transports.sim import SimTransport
from helpers.bridge import LENIENT, accounted, run_frames, wait_for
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
        # half the 400 us round trip, and a fit residual: what the PULSE_BY deadline gives up
        assert 200 <= client.counters()["clock_uncertainty_us"] < 50_000
        assert wait_for(lambda: client.link.counters.heartbeats >= 2)
        events = client.drain_events()
        assert any(isinstance(e, m.Heartbeat) and e.status & m.STATUS_CONFIGURED for e in events)
    assert client.counters()["connects"] == 1


def test_ack_timestamps_agree_with_the_pin_edges():
    tr = SimTransport("sim://?latency_us=300&jitter_us=100&drift_ppm=40")
    with SyncClient(tr, **LENIENT) as client:
        run_frames(client, 60)
        assert wait_for(lambda: client.counters()["acked"] == 60)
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
    with SyncClient(tr, **LENIENT) as client:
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


def test_send_pulse_without_a_device_is_no_device_and_nothing_is_kept():
    tr = SimTransport("sim://?reconnect_ms=60000")
    tr.unplug()
    client = SyncClient(tr)
    assert client.send_pulse(0) is PulseStatus.NO_DEVICE  # before open
    client.open(wait=False)
    try:
        assert all(client.send_pulse(i) is PulseStatus.NO_DEVICE for i in range(1, 100))
        c = client.counters()
        assert c["pulses_no_device"] == 100 and c["pulses_sent"] == 0 and c["pending_acks"] == 0
        assert client.drain_missing() == []  # the loop has the immediate code; nothing later
    finally:
        client.close()
    assert client.send_pulse(100) is PulseStatus.CLOSED


def test_barcode_encodes_the_pulse_count_on_the_pin():
    tr = SimTransport("sim://")
    cfg = m.Config(barcode_interval_s=1, barcode_bit_ms=2)
    with SyncClient(tr, config=cfg, **LENIENT) as client:
        run_frames(client, 5, period_s=0.003)
        assert wait_for(lambda: any(p.frame_id == -1 for p in tr.device.pin_log), 3.0)
        time.sleep(0.05)
    bits = [p for p in tr.device.pin_log if p.frame_id == -1]
    start = bits[0]
    assert start.end_us - start.start_us == 4000  # start bit: 2 x bit time
    value = sum(1 << ((b.start_us - start.start_us - 6000) // 2000) for b in bits[1:])
    assert value == 5


def test_close_resolves_every_pulse_and_none_follows_the_stop():
    tr = SimTransport("sim://?slow_us=5000&rx_queue_frames=64")
    client = SyncClient(tr, **LENIENT).open()
    statuses = [client.send_pulse(i) for i in range(40)]  # a 200 msg/s device: most are unanswered at close
    client.close()
    assert tr.device.stopped and client.link.stopped.is_set()
    sent = statuses.count(PulseStatus.SENT)
    missing = client.drain_missing()
    c = client.counters()
    assert sent == c["pulses_sent"] and c["acked"] + len(missing) == sent
    assert {p.status for p in missing} <= {PulseStatus.CLOSED, PulseStatus.BUSY, PulseStatus.NO_ACK}
    assert accounted(client) == 40
    assert client.send_pulse(40) is PulseStatus.CLOSED and accounted(client) == 41
