"""``vpigeon bench soak`` for ~20 s, one fault of each kind: every pulse accounted, the log intact after kill -9.

The real daemon (subprocess) with the C host build behind the byte-corrupting
relay on a stable symlink: an unplug/replug, a corruption burst, a hang and a
reboot. Asserted are the accounting invariants only (no timing thresholds;
detection times are reported by the benchmark, not checked here).
"""

from __future__ import annotations

import json
import shutil

from conftest import require, require_egl

from benchmarks import soak
from benchmarks.soak_faults import FAULT_KINDS

#: what an edge whose frame has no ACK may be put down to
EXPLAINED = {f"ACK lost: {k}" for k in FAULT_KINDS} | {"kill -9 tail"}


def test_soak_accounts_for_every_pulse_through_one_fault_of_each_kind(tmp_path, rig_bundle):
    require_egl()
    require("a C compiler and make (the firmware host build)", bool(shutil.which("cc") and shutil.which("make")),
            "apt-get install -y gcc make")
    out = tmp_path / "soak"
    argv = ["vpigeon bench soak", "--seconds", "18", "--order", "cycle", "--gap-s", "2.5:3.5",
            "--durations", "fixed", "--size", "96x64", "--burners", "0", "--bundle", str(rig_bundle),
            "--out", str(out)]
    assert soak.main(argv) == 0
    res = json.loads((out / "soak.json").read_text())

    assert sorted(f["kind"] for f in res["faults"]) == sorted(FAULT_KINDS)
    assert len(res["device_instances"]) == 2  # the unplug: a new host build behind the same name

    # kill -9: the log is intact and readable read-only, the content process went with the daemon
    assert res["integrity"]["integrity_check"] == "ok"
    acc = res["accounting"]
    assert res["integrity"]["frames_readable"] == acc["frames"] > 0
    assert not res["clean_end"] and res["kill"]["children_left_after_5s"] == []

    # every presented frame (before the kill -9 tail) ends with a final pulse outcome
    assert acc["presented"] > 0 and acc["unaccounted"] == 0
    # every ACK names an edge on the wire; every other edge is put down to a fault that lost its ACK
    assert acc["acked"] > 0 and acc["acked_without_edge_count"] == 0 and acc["acked_with_edge"] == acc["acked"]
    assert set(acc["edges_without_ack_by_cause"]) <= EXPLAINED, acc["edges_without_ack_by_cause"]
    # each fault that should raise a link event raised it (its time is only reported)
    by_kind = res["detection"]["by_kind"]
    for kind in ("unplug", "hang", "reboot"):
        assert by_kind[kind]["due"] == by_kind[kind]["detected"] == 1, (kind, by_kind[kind])
    assert by_kind["unplug"]["reconnect_max_ms"] is not None  # and it came back after the replug
