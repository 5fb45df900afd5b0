"""Faults: each gives no crash and a counter that says what happened (issue 5, item 6)."""

from __future__ import annotations

import os
import time

from firmware_bridge import messages as m
from firmware_bridge.codec import encode_frame
from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus
from firmware_bridge.simserve import PtyDeviceServer
from firmware_bridge.transports.sim import SimTransport

from helpers.bridge import LENIENT, accounted, run_frames, wait_for


def test_corrupted_dropped_duplicated_bytes_are_counted_and_survived():
    tr = SimTransport("sim://?corrupt=0.004&drop=0.002&duplicate=0.002&seed=3")
    client = SyncClient(tr, ack_timeout_ms=100, **LENIENT).open()
    try:
        run_frames(client, 240, period_s=0.002)
        assert wait_for(lambda: accounted(client) == 240)
        c = client.counters()
    finally:
        client.close()
    f = tr.faults
    assert f.bytes_corrupted and f.bytes_dropped and f.bytes_duplicated
    bad_frames = c["crc_errors"] + c["cobs_errors"] + c["short_frames"] + c["malformed_bad_length"] \
        + c["malformed_unknown_type"] + c["seq_duplicates"]
    assert bad_frames > 0  # the host saw and counted damaged replies
    # ~0.8 % of bytes damaged, ~26 bytes per PULSE + ACK: about 80 % of pulses should get through
    assert c["acked"] > 0.6 * 240  # it kept working
    assert sum(v for k, v in c.items() if k.startswith("missing_")) == 240 - c["acked"]
    assert tr.device.rx_errors > 0  # the device counted the damaged PULSEs it threw away


def test_garbage_before_the_first_delimiter_resyncs_within_one_frame():
    tr = SimTransport("sim://?garbage=200&seed=5")
    with SyncClient(tr, **LENIENT) as client:
        run_frames(client, 10, period_s=0.003)
        assert wait_for(lambda: client.counters()["acked"] == 10)
        c = client.counters()
    assert tr.faults.garbage_bytes == 200
    assert c["partial_frames"] + c["crc_errors"] + c["cobs_errors"] + c["short_frames"] + c["overruns"] >= 1
    assert c["connects"] == 1


def test_acks_lost_on_a_noisy_cable_are_settled_by_the_next_ack_mask():
    """Bytes corrupted both ways: every pulse whose edge the device drove ends ACKED or FIRED, no other one does."""
    tr = SimTransport("sim://?corrupt=0.01&seed=11")
    client = SyncClient(tr, ack_timeout_ms=2000, **LENIENT).open()
    try:
        run_frames(client, 300, period_s=0.002)
        tr.p_corrupt = 0.0  # a clean tail: the last noisy frames get a good ACK_MASK after them
        run_frames(client, 5, period_s=0.002, first=300)
        assert wait_for(lambda: accounted(client) == 305)
        acks = {a.frame_id: a for a in client.drain_acks()}
        missing = client.drain_missing()
        c = client.counters()
    finally:
        client.close()
    driven = {p.start_us % (1 << 32): p.frame_id for p in tr.device.pin_log if p.frame_id >= 0}
    fired = {p.frame_id for p in missing if p.status is PulseStatus.FIRED}
    assert set(acks) | fired == set(driven.values()) and not set(acks) & fired
    assert all(driven.get(a.device_us % (1 << 32)) == f for f, a in acks.items())  # recovered ACKs keep their time
    assert c["acks_recovered"] > 0 and c["crc_errors"] + c["cobs_errors"] > 0
    assert {p.status for p in missing} <= {PulseStatus.FIRED, PulseStatus.NO_EDGE}
    assert any(p.status is PulseStatus.NO_EDGE for p in missing)  # PULSEs destroyed on their way in


def test_unplug_mid_run_then_replug_resumes_with_lost_pulses_known():
    tr = SimTransport("sim://?disconnect_after=60&reconnect_ms=250")
    client = SyncClient(tr, **LENIENT).open()
    try:
        statuses = []
        for i in range(150):  # 1.25 s at 120 Hz; the loop never blocks meanwhile
            statuses.append(client.send_pulse(i))
            time.sleep(1 / 120)
        assert wait_for(lambda: accounted(client) == 150)
        c = client.counters()
        acked = {a.frame_id for a in client.drain_acks()}
        missing = client.drain_missing()
    finally:
        client.close()
    assert tr.faults.disconnects == 1 and c["disconnects"] == 1 and c["reconnects"] == 1
    lost = {p.frame_id for p in missing}
    not_sent = {i for i, st in enumerate(statuses) if st is not PulseStatus.SENT}
    assert acked | lost | not_sent == set(range(150)) and not acked & lost and not (acked | lost) & not_sent
    assert {statuses[i] for i in not_sent} <= {PulseStatus.DISCONNECTED}
    lost |= not_sent
    assert 5 <= len(lost) <= 90  # ~250 ms of frames plus the handshake (fewer if the machine is loaded)
    assert {p.status for p in missing} <= {PulseStatus.DISCONNECTED, PulseStatus.NO_ACK}
    assert max(acked) == 149  # resumed to the end
    assert tr.device.boots == 2  # it was a fresh device after the replug


def test_device_slower_than_120_hz_refuses_pulses_now_and_keeps_nothing():
    tr = SimTransport("sim://?slow_us=20000&rx_queue_frames=4")  # 50 messages/s at most
    client = SyncClient(tr, **LENIENT).open()
    try:
        statuses = []
        for i in range(120):
            statuses.append(client.send_pulse(i))
            time.sleep(1 / 120)
        assert wait_for(lambda: accounted(client) == 120, 10)
        c = client.counters()
    finally:
        client.close()
    assert not tr.device.rx_overrun  # a full device buffer refused the write; no frame fell on its floor
    assert statuses.count(PulseStatus.WOULD_BLOCK) == c["pulses_would_block"] > 0
    assert 20 < c["acked"] < 120


def test_malformed_replies_are_ignored_and_counted():
    tr = SimTransport("sim://")
    with SyncClient(tr, **LENIENT) as client:
        tr.inject(encode_frame(bytes((0xC3, 200))))  # unknown type
        tr.inject(encode_frame(bytes((m.Ack.TYPE, 201, 1, 2))))  # ACK with a 2-byte body
        tr.inject(m.encode(m.Pulse(7, 0), 202))  # a host->device type from the device
        tr.inject(b"\x05\x11\x22\x00")  # bad COBS
        tr.inject(m.encode(m.Ack(999_999, 5), 203) * 2)  # unknown frame id, then a duplicate seq
        run_frames(client, 5, period_s=0.003)
        assert wait_for(lambda: client.counters()["acked"] == 5)
        c = client.counters()
    assert c["malformed_unknown_type"] == 1 and c["malformed_bad_length"] == 1
    assert c["wrong_direction"] == 1 and c["cobs_errors"] == 1
    assert c["unexpected_acks"] == 1 and c["seq_duplicates"] >= 1


def test_device_errors_busy_are_mapped_to_frames():
    tr = SimTransport("sim://")
    with SyncClient(tr, config=m.Config(pulse_width_us=20000), **LENIENT) as client:
        for i in range(8):  # 20 ms pulses sent at once: 1 active + 4 queued, the 6th is BUSY
            client.send_pulse(i)
        assert wait_for(lambda: accounted(client) == 8, 3)
        missing = client.drain_missing()
    assert missing[0] == (5, PulseStatus.BUSY) and missing[0].reason == "busy"
    assert client.counters()["missing_busy"] >= 1
    assert client.counters()["device_errors"] >= 1


def test_host_timeout_puts_the_device_in_its_safe_state():
    tr = SimTransport("sim://")
    with SyncClient(tr, config=m.Config(host_timeout_ms=100, heartbeat_ms=50), ping_interval_s=10) as client:
        run_frames(client, 3)
        assert wait_for(lambda: tr.device.host_timeout_seen, 2)
        assert wait_for(lambda: client.counters()["device_host_timeouts"] == 1, 2)
    assert tr.device.stopped


def test_replug_under_a_new_port_name_is_found_through_a_stable_symlink(tmp_path):
    """Like /dev/serial/by-id: the link is re-resolved on every reconnect; the tty behind it changes."""
    link = tmp_path / "usb-vpigeon_sync_SER1-if00"
    first = PtyDeviceServer("sim://")
    os.symlink(first.path, link)
    client = SyncClient(f"serial://{link}", **LENIENT).open()
    second = None
    try:
        run_frames(client, 10, period_s=0.003)
        assert wait_for(lambda: client.counters()["acked"] == 10)
        first.close()  # unplug
        assert wait_for(lambda: client.counters()["disconnects"] == 1)
        second = PtyDeviceServer("sim://")  # replug: a new /dev/pts/N
        os.unlink(link)
        os.symlink(second.path, link)
        assert wait_for(lambda: client.counters()["reconnects"] == 1)
        run_frames(client, 10, period_s=0.003, first=10)
        assert wait_for(lambda: client.counters()["acked"] == 20)
        assert client.transport.port == str(link)
    finally:
        client.close()
        if second is not None:
            second.close()
