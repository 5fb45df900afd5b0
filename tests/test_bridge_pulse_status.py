"""send_pulse writes now, from the calling thread, and says why when it cannot (every PulseStatus).

The fakes are subclasses of the real ``SimTransport`` that change one thing
(a write that tears, a write that stalls, a device that never answers); the
would-block case is a real pty whose reader (the C firmware's host build,
SIGSTOPped) never reads.
"""

from __future__ import annotations

import gc
import os
import signal
import threading
import time
import tracemalloc

import pytest

from firmware_bridge.host import SyncClient
from firmware_bridge.pulses import PulseStatus
from firmware_bridge.transports.sim import SimTransport

from helpers.bridge import LENIENT, FwHost, accounted, build_fw_host, wait_for

S = PulseStatus


class _TearsOnce(SimTransport):
    """Takes only the first 5 bytes of the next non-blocking write (an OS buffer with 5 bytes free)."""

    tear = False

    def write_nowait(self, data) -> int:
        if self.tear:
            self.tear = False
            return super().write_nowait(bytes(data)[:5])
        return super().write_nowait(data)


class _StallingWrites(SimTransport):
    """A waiting write (the reader thread's kind) that blocks until released, holding the link's write lock."""

    def __init__(self, url: str = "sim://"):
        super().__init__(url)
        self.stall, self.entered, self.release = threading.Event(), threading.Event(), threading.Event()

    def write(self, data: bytes) -> None:
        if self.stall.is_set():
            self.entered.set()
            self.release.wait(5)
        super().write(data)


class _NeverAnswers(SimTransport):
    """A device that takes every non-blocking write and never answers it."""

    def write_nowait(self, data) -> int:
        self._check()
        return len(data)


def test_sent_then_acked():
    with SyncClient("sim://") as client:
        assert client.send_pulse(0) is S.SENT
        assert wait_for(lambda: client.counters()["acked"] == 1)
        assert [a.frame_id for a in client.drain_acks()] == [0] and client.drain_missing() == []


def test_link_down_is_disconnected_now_and_for_the_pulses_in_flight():
    tr = SimTransport("sim://?slow_us=50000&reconnect_ms=60000")  # the device takes 50 ms per message
    client = SyncClient(tr).open()
    try:
        assert client.send_pulse(0) is S.SENT
        tr.unplug()
        assert wait_for(lambda: client.counters()["disconnects"] == 1)
        assert client.send_pulse(1) is S.DISCONNECTED
        assert client.drain_missing() == [(0, S.DISCONNECTED)]
        c = client.counters()
        assert c["pulses_disconnected"] == 1 and c["missing_disconnected"] == 1 and accounted(client) == 2
    finally:
        client.close()


def test_a_torn_write_is_would_block_and_the_next_frame_is_clean():
    tr = _TearsOnce("sim://")
    with SyncClient(tr) as client:
        tr.tear = True
        assert client.send_pulse(0) is S.WOULD_BLOCK  # 5 of 12 bytes went out: the device will discard them
        assert client.send_pulse(1) is S.SENT  # starts with a 0x00 that ends the torn frame
        assert wait_for(lambda: client.counters()["acked"] == 1)
        assert [a.frame_id for a in client.drain_acks()] == [1] and client.drain_missing() == []
        assert client.counters()["pulse_writes_torn"] == 1
        assert wait_for(lambda: tr.device.rx_errors == 1)  # the torn frame, counted by the device


def test_a_write_lock_held_longer_than_the_bounded_wait_is_contended():
    tr = _StallingWrites()
    with SyncClient(tr) as client:
        tr.stall.set()
        pinger = threading.Thread(target=client.link.send_ping)  # holds the lock inside a stalled write
        pinger.start()
        try:
            assert tr.entered.wait(5)
            assert client.send_pulse(0) is S.CONTENDED
        finally:
            tr.stall.clear()
            tr.release.set()
            pinger.join(5)
        assert client.send_pulse(1) is S.SENT
        assert client.counters()["pulses_contended"] == 1


def test_a_device_that_never_answers_fills_the_ledger_then_queue_full():
    client = SyncClient(_NeverAnswers("sim://"), ack_timeout_ms=60_000).open()
    try:
        capacity = client.link.ledger.capacity
        statuses = [client.send_pulse(i) for i in range(capacity + 10)]
    finally:
        client.close()
    assert statuses == [S.SENT] * capacity + [S.QUEUE_FULL] * 10
    missing = client.drain_missing()
    assert len(missing) == capacity and {p.status for p in missing} == {S.CLOSED}  # unanswered at close


@pytest.fixture(scope="module")
def fw_host_binary():
    return build_fw_host()


def _fill(path: str) -> int:
    """Write into the pty until the kernel takes no more; return the bytes written."""
    fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK | os.O_NOCTTY)
    total = 0
    try:
        for chunk in (b"\x00" * 256, b"\x00"):
            while True:
                try:
                    total += os.write(fd, chunk)
                except BlockingIOError:
                    break
    finally:
        os.close(fd)
    return total


def test_a_pty_whose_reader_never_reads_is_would_block_and_recovers(fw_host_binary, tmp_path):
    dev = FwHost(fw_host_binary, tmp_path / "edges.csv")
    client = SyncClient(dev.path, liveness_timeout_ms=60_000, **LENIENT).open()  # the device is stopped
    try:
        assert client.send_pulse(0) is S.SENT
        assert wait_for(lambda: client.counters()["acked"] == 1)
        os.kill(dev.proc.pid, signal.SIGSTOP)  # the device stops reading its pty
        try:
            assert _fill(dev.path) > 4096  # the kernel's pty buffer, now full
            assert client.send_pulse(1) is S.WOULD_BLOCK  # never waits for room
            assert client.counters()["pulses_would_block"] == 1
        finally:
            os.kill(dev.proc.pid, signal.SIGCONT)  # it reads the zeros (empty frames; some overrun its UART)
        frames = iter(range(2, 10_000))
        assert wait_for(lambda: client.send_pulse(next(frames)) is S.SENT, 10)
        assert wait_for(lambda: client.drain_acks(), 10)
    finally:
        client.close()
        dev.stop()


def _lock_free(lock) -> bool:
    """True when nobody holds ``lock`` (taken and released at once)."""
    if not lock.acquire(False):
        return False
    lock.release()
    return True


def test_send_pulse_keeps_no_allocation_beyond_the_call(fw_host_binary, tmp_path):
    """SENT pulses into a pty (device stopped, so the reader thread is idle): no traced growth.

    Three windows of 300 calls; a per-call leak grows every one of them, a
    transient of another thread only one, so the smallest window is the measure.
    """
    dev = FwHost(fw_host_binary, tmp_path / "edges.csv")
    client = SyncClient(dev.path, ack_timeout_ms=60_000, liveness_timeout_ms=60_000, **LENIENT).open()
    try:
        for i in range(200):  # warm up (first-call caches)
            client.send_pulse(i)
            time.sleep(0.002)  # the device queues 4 pulses behind the active one
        assert wait_for(lambda: client.counters()["acked"] == 200)
        client.drain_acks()
        os.kill(dev.proc.pid, signal.SIGSTOP)
        # the reader still PINGs the stopped device (every 250 ms until the clock's rate is
        # fitted), holding the port's write lock meanwhile: start right after one has left
        pings = client.counters()["pings_sent"]
        assert wait_for(lambda: client.counters()["pings_sent"] > pings, 5)
        assert wait_for(lambda: _lock_free(client.link.writer.lock), 5)
        statuses, growth = [S.NONE] * 900, [0, 0, 0]
        t0 = time.monotonic()
        try:
            gc.collect()
            tracemalloc.start()
            for w in range(3):
                before = tracemalloc.get_traced_memory()[0]
                for i in range(w * 300, w * 300 + 300):
                    statuses[i] = client.send_pulse(200 + i)
                gc.collect()
                growth[w] = tracemalloc.get_traced_memory()[0] - before
            tracemalloc.stop()
        finally:
            os.kill(dev.proc.pid, signal.SIGCONT)
        window_s = time.monotonic() - t0
        assert statuses == [S.SENT] * 900, f"{window_s:.3f} s after a PING: {sorted(set(statuses))}"
        # one retained 16-byte object per call would be 4.8 kB in each window
        assert min(growth) < 1024, growth
    finally:
        client.close()
        dev.stop()


def test_no_device_keeps_no_allocation_either():
    tr = SimTransport("sim://?reconnect_ms=60000")
    tr.unplug()
    client = SyncClient(tr).open(wait=False)
    try:
        for i in range(100):
            client.send_pulse(i)
        gc.collect()
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        for i in range(2000):
            client.send_pulse(i)
        growth = tracemalloc.get_traced_memory()[0] - before
        tracemalloc.stop()
    finally:
        client.close()
    assert growth < 2048, growth
