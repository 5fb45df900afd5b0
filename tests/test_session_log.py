"""Session log: rows, sync join, overrun accounting, export and summary CLIs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from controller.cli_session import main as session_main
from controller.records import (COL_FRAME, COL_MODE, COL_PATCH, COL_PRESENTED, COL_PULSE, COL_PULSE_STATUS,
                                COL_SCHEDULED, COL_STARTED, FrameRing)
from firmware_bridge.pulses import PulseStatus
from controller.session_log import SessionLog
from controller.session_read import read_events, read_frames, read_meta, summarize
from vpigeon.errors import SessionError

T = 8_333_333


class FakeSyncSource:
    """ACK / photodiode records shaped like firmware_bridge.host's (4 fields)."""

    def __init__(self):
        self.acks, self.pd = [], []
        self.connected = True

    def drain_acks(self):
        out, self.acks = self.acks, []
        return out

    def drain_photodiode(self):
        out, self.pd = self.pd, []
        return out


def _fill(ring, k, t0=10**12, pulse_status=0):
    i = ring.slot()
    ring.flags[i, COL_PULSE_STATUS] = pulse_status
    ring.times[i, COL_FRAME] = k
    ring.times[i, COL_SCHEDULED] = t0 + k * T
    ring.times[i, COL_STARTED] = t0 + k * T + 1000
    ring.times[i, COL_PRESENTED] = t0 + k * T + 2_000_000
    ring.times[i, COL_PULSE] = t0 + k * T + 2_050_000
    ring.flags[i, COL_PATCH] = k % 2 == 0
    ring.flags[i, COL_MODE] = 0
    ring.pose[i] = np.arange(24) + k
    ring.world_pos_mm[i] = k
    ring.world_rot[i] = np.eye(3)
    ring.commit()


def _log(tmp_path, src=None, latency_ms=3.0):
    ring = FrameRing(256)
    log = SessionLog(tmp_path / "s.sqlite", ring, {"format": "vpigeon-session", "period_ns": T, "seed": 1},
                     flush_interval_s=0.05, sync_source=src, display_latency_ns=int(latency_ms * 1e6),
                     period_ns=T)
    return ring, log


def test_rows_and_sync_join(tmp_path):
    src = FakeSyncSource()
    ring, log = _log(tmp_path, src)
    t0 = 10**12
    for k in range(10):
        _fill(ring, k)
    # ACK for frame 3 and one for frame 12 (not logged yet); photodiode edges 3 ms after presents
    src.acks = [(3, 777, t0 + 3 * T + 2_100_000, 0), (12, 999, t0 + 12 * T + 2_100_000, 0)]
    src.pd = [(1, 500 + k, t0 + k * T + 2_000_000 + 3_000_000, k) for k in (0, 2)]
    src.pd += [(0, 601, t0 + 1 * T + 2_000_000 + 3_000_000, 1)]
    assert log.flush() == 10
    for k in range(10, 14):
        _fill(ring, k)
    log.flush()
    log.close()
    rows = read_frames(tmp_path / "s.sqlite")
    assert rows["frame_id"].tolist() == list(range(14))
    assert rows["device_pulse_us"][3] == 777 and rows["device_pulse_us"][12] == 999  # late frame joined later
    assert (rows["device_pulse_us"] >= 0).sum() == 2
    assert rows["photodiode_us"][0] == 500 and rows["photodiode_us"][2] == 502 and rows["photodiode_us"][1] == 601
    assert (rows["photodiode_us"] >= 0).sum() == 3
    assert np.array_equal(rows["pose"][5], np.arange(24, dtype=np.float32) + 5)
    assert read_meta(tmp_path / "s.sqlite")["seed"] == 1
    assert log.unjoined_acks == 0 and log.unjoined_photodiode == 0


class FakeOutcomeSource(FakeSyncSource):
    """Also later pulse outcomes, like ``SyncClient.drain_missing``."""

    def __init__(self):
        super().__init__()
        self.missing = []

    def drain_missing(self):
        out, self.missing = self.missing, []
        return out


def test_a_link_loss_outcome_is_revised_by_a_late_ack_or_fired(tmp_path):
    """Frames 1-3 left link_timeout / disconnected by a link loss; the device comes back and says 1 and 2
    fired (an ACK with its time, a FIRED); 3 stays. An ACK never overrides a final non-link status."""
    src = FakeOutcomeSource()
    ring, log = _log(tmp_path, src)
    for k in range(5):
        _fill(ring, k, pulse_status=PulseStatus.SENT)
    src.missing = [(1, PulseStatus.LINK_TIMEOUT), (2, PulseStatus.DISCONNECTED), (3, PulseStatus.LINK_TIMEOUT),
                   (4, PulseStatus.LATE)]
    log.flush()
    src.acks = [(1, 4242, None, 0), (4, 4343, None, 0)]
    src.missing = [(2, PulseStatus.FIRED)]
    log.flush()
    log.close()
    rows = read_frames(tmp_path / "s.sqlite")
    status = [PulseStatus(int(x)) for x in rows["pulse_status"]]
    assert status == [PulseStatus.SENT, PulseStatus.ACKED, PulseStatus.FIRED, PulseStatus.LINK_TIMEOUT,
                      PulseStatus.LATE]
    assert rows["device_pulse_us"][1] == 4242


def test_a_no_ack_outcome_is_settled_by_the_heartbeat_count(tmp_path):
    """Frames 1-3 NO_ACK; the device's count later says 1 fired and 2 did not (in separate flushes).
    Nothing else overrides a final status: a LATE frame stays LATE, and 3 stays NO_ACK."""
    src = FakeOutcomeSource()
    ring, log = _log(tmp_path, src)
    for k in range(5):
        _fill(ring, k, pulse_status=PulseStatus.SENT)
    src.missing = [(1, PulseStatus.NO_ACK), (2, PulseStatus.NO_ACK), (3, PulseStatus.NO_ACK), (4, PulseStatus.LATE)]
    log.flush()
    src.missing = [(1, PulseStatus.FIRED), (2, PulseStatus.NO_EDGE), (4, PulseStatus.NO_EDGE)]
    log.flush()
    log.close()
    status = [PulseStatus(int(x)) for x in read_frames(tmp_path / "s.sqlite")["pulse_status"]]
    assert status == [PulseStatus.SENT, PulseStatus.FIRED, PulseStatus.NO_EDGE, PulseStatus.NO_ACK,
                      PulseStatus.LATE]


@pytest.mark.timing_sensitive
def test_background_thread_flushes_while_the_log_is_open(tmp_path):
    """The writer thread commits on its own (no close, no explicit flush): a reader sees the rows.

    How soon (within the flush interval) depends on the thread being scheduled: `vpigeon
    bench timing` measures the flush delay; here a generous deadline only bounds the wait.
    """
    import time
    ring, log = _log(tmp_path)
    log.start()
    for k in range(5):
        _fill(ring, k)
    deadline = time.monotonic() + 30.0
    seen = 0
    while seen < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
        seen = len(read_frames(tmp_path / "s.sqlite")["frame_id"])
    assert seen == 5  # visible before close
    log.event("error", 4, {"what": "test"})
    log.close()
    assert [e["kind"] for e in read_events(tmp_path / "s.sqlite")] == ["error"]


def test_ring_overrun_is_counted_never_blocks():
    ring = FrameRing(64)
    for k in range(100):
        _fill(ring, k)
    batch = ring.take()
    assert batch["times"][:, COL_FRAME].tolist() == list(range(36, 100))
    assert ring.overruns == 36 and ring.take() is None


def test_existing_file_and_non_session_are_refused(tmp_path):
    ring, log = _log(tmp_path)
    log.close()
    with pytest.raises(SessionError, match="exists"):
        _log(tmp_path)
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database" * 100)
    with pytest.raises(SessionError, match="not a vpigeon session"):
        read_frames(junk)
    with pytest.raises(SessionError, match="no such session"):
        read_frames(tmp_path / "none.sqlite")


def test_export_and_summary_cli(tmp_path, capsys):
    ring, log = _log(tmp_path)
    for k in range(20):
        _fill(ring, k)
    log.close()
    s = tmp_path / "s.sqlite"
    assert session_main(["session", "export", str(s), "--csv"]) == 0
    with open(tmp_path / "s.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 20 and table[7]["frame_id"] == "7" and table[7]["mode"] == "generate"
    assert float(table[7]["pose_2"]) == 9.0 and float(table[7]["body_x_mm"]) == 7.0
    assert session_main(["session", "export", str(s), "--npz", "--out", str(tmp_path / "x.npz")]) == 0
    with np.load(tmp_path / "x.npz") as z:
        assert z["world_rot"].shape == (20, 4, 3, 3) and json.loads(str(z["meta"]))["seed"] == 1
    capsys.readouterr()
    assert session_main(["session", "summary", str(s), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 20 and summary["dropped"] == 0
    assert summary["wake_lateness"]["p50_us"] == pytest.approx(1.0)  # started - scheduled
    assert summary["present_lateness_us"]["median"] == pytest.approx(2000.0)  # presented - scheduled
    assert summary["present_lateness_us"]["p99_9"] == pytest.approx(2000.0) and summary["late"] == 0
    assert summary["sync"]["missing_acks"] == 20  # no device: every frame is a sync gap
    assert session_main(["session", "summary", str(s)]) == 0
    assert "presented 20, dropped 0" in capsys.readouterr().out
    assert summarize(s)["stages"]["pulse"]["p50_us"] == pytest.approx(50.0)
