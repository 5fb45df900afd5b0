"""The soak's targets and its readable table (:mod:`benchmarks.soak`)."""

from __future__ import annotations

from benchmarks.soak_report import DETECTION_TARGET_MS


def targets(res: dict) -> dict:
    """Each target of issue 15's fault storm: ``{"value": ..., "met": bool}``."""
    acc, det = res["accounting"], res["detection"]["by_kind"]
    due = {k: v for k, v in det.items() if v["expected_event"]}
    worst = max((v["max_ms"] for v in due.values() if v["max_ms"] is not None), default=None)
    return {
        "wire_equals_acked": {"value": {"edges_on_wire": acc["edges_on_wire"], "acked": acc["acked"],
                                        "acked_without_edge": len(acc["acked_without_edge"]),
                                        "edges_without_ack": acc["edges_without_ack_in_window"]},
                              "met": not acc["acked_without_edge"] and acc["edges_without_ack_in_window"] == 0},
        "every_unacked_edge_explained": {"value": acc["edges_without_ack_by_cause"].get("unexplained", 0),
                                         "met": not acc["acked_without_edge"]
                                         and "unexplained" not in acc["edges_without_ack_by_cause"]},
        "no_pulse_late": {"value": {"late_vs_present": acc["late_vs_present"], "late_vs_send": acc["late_vs_send"],
                                    "max_edge_minus_present_ms": acc["edge_minus_present"].get("max_ms")},
                          "met": acc["late_vs_present"] == 0},
        "nothing_unaccounted": {"value": acc["unaccounted"], "met": acc["unaccounted"] == 0},
        "every_fault_detected": {"value": {k: f"{v['detected']}/{v['due']}" for k, v in due.items()},
                                 "met": all(v["detected"] == v["due"] for v in due.values())},
        "detection_le_500ms": {"value": worst, "met": worst is not None and worst <= DETECTION_TARGET_MS},
        "log_integrity_after_kill9": {"value": res["integrity"]["integrity_check"],
                                      "met": res["integrity"]["integrity_check"] == "ok"},
    }


def _ms(v) -> str:
    return "-" if v is None else f"{v:.1f}"


def print_table(res: dict) -> None:
    acc, rss = res["accounting"], res["rss"]
    m = res["machine"]
    print(f"soak {res['seconds']:.0f} s, {res['size']} at 120 Hz, {res['burners']} burners, "
          f"daemon FIFO {res['fifo']}, device FIFO {res['device_fifo']}, loadavg "
          f"{m['loadavg_start'][0]:.2f} -> {m['loadavg_end'][0]:.2f} on {m['cpus']} CPUs, "
          f"daemon CPU {res['kill']['daemon_cpu_s']:.0f} s")
    print(f"frames {acc['frames']}  presented {acc['presented']}  dropped {acc['dropped']}  "
          f"device plug-ins {len(res['device_instances'])}  faults {len(res['faults'])}")
    print(f"pulses on the wire {acc['edges_on_wire']}  logged ACKED {acc['acked']}  ACKED with edge "
          f"{acc['acked_with_edge']}  ACKED without edge {len(acc['acked_without_edge'])}  "
          f"edges without ACK {len(acc['edges_without_ack'])}")
    print(f"  edges without ACK by frame status {acc['edges_without_ack_by_status']}, by cause "
          f"{acc['edges_without_ack_by_cause']}")
    print(f"pulse status (presented frames): {acc['pulse_status']}")
    print(f"unaccounted (before the kill -9 tail): {acc['unaccounted']}   tail {acc['tail']['frames']} frames "
          f"{acc['tail']['pulse_status']}")
    for key in ("edge_minus_present", "edge_minus_send"):
        s = acc[key]
        if s.get("n"):
            print(f"  {key:18s} n {s['n']:7d}  median {s['median_ms']:.3f}  p99 {s['p99_ms']:.3f}  "
                  f"max {s['max_ms']:.3f} ms (limit {acc['max_pulse_delay_ms']} ms)")
    print("fault        n  due  detected  event             median ms  max ms  >500ms  reconnect max ms  frames not ACKED")
    for kind, v in res["detection"]["by_kind"].items():
        print(f"  {kind:9s} {v['faults']:3d} {v['due']:4d} {v['detected']:9d}  {str(v['expected_event']):17s} "
              f"{_ms(v['median_ms']):>9s} {_ms(v['max_ms']):>7s} {v['over_target']:7d} "
              f"{_ms(v['reconnect_max_ms']):>17s}  {v['frames_not_acked']}")
    print("  (due: faults that should raise the event; a hang shorter than the liveness timeout is not one)")
    for who in ("daemon", "content"):
        r = rss[who]
        if r.get("samples"):
            print(f"RSS {who:8s} start {r['start_mb']} MB  end {r['end_mb']} MB  max {r['max_mb']} MB")
    i = res["integrity"]
    print(f"after kill -9: integrity_check {i['integrity_check']}, {i['frames_readable']} frames readable "
          f"read-only, children left {res['kill']['children_left_after_5s']}")
    for name, t in res["targets"].items():
        print(f"  target {name:26s} {'met' if t['met'] else 'MISSED'}: {t['value']}")
