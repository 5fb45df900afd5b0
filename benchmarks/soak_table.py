"""The soak's targets and its readable table (:mod:`benchmarks.soak`)."""

from __future__ import annotations

from benchmarks.soak_report import DETECTION_TARGET_MS


def targets(res: dict) -> dict:
    """Each target of issue 15's fault storm: ``{"value": ..., "met": bool}``."""
    acc, det = res["accounting"], res["detection"]["by_kind"]
    due = {k: v for k, v in det.items() if v["expected_event"]}
    worst = max((v["max_ms"] for v in due.values() if v["max_ms"] is not None), default=None)
    return {
        "wire_equals_logged_sent": {
            "value": {"edges_on_wire": acc["edges_on_wire"], "acked": acc["acked"], "fired": acc.get("fired", 0),
                      "acked_without_edge": acc["acked_without_edge_count"],
                      "fired_without_edge": acc.get("fired_without_edge_count", 0),
                      "edges_without_ack": acc["edges_without_ack_in_window"]},
            "met": acc["acked_without_edge_count"] == 0 and acc.get("fired_without_edge_count", 0) == 0
            and acc["edges_without_ack_in_window"] == 0},
        "every_unacked_edge_explained": {"value": acc["edges_without_ack_by_cause"].get("unexplained", 0),
                                         "met": acc["acked_without_edge_count"] == 0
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
          f"{acc['acked_with_edge']}  ACKED without edge {acc['acked_without_edge_count']}  "
          f"logged FIRED {acc.get('fired', 0)} (with edge {acc.get('fired_with_edge', 0)})  "
          f"edges without ACK {acc['edges_without_ack_count']}")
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


def markdown(res: dict) -> str:
    """The figures of a soak as Markdown tables (for docs/reliability.md)."""
    acc, m = res["accounting"], res["machine"]
    dc = res.get("device_counters") or {}  # the last periodic write before the kill -9
    lines = [f"`{res['command']}`: {res['seconds'] / 60:.0f} min, {res['size']} at 120 Hz, "
             f"{res['burners']} burners, daemon `fifo_priority = {res['fifo']}`, host build and relay at "
             f"SCHED_FIFO {res['device_fifo']}, load average {m['loadavg_start'][0]:.2f} -> "
             f"{m['loadavg_end'][0]:.2f} on {m['cpus']} CPUs, daemon CPU {res['kill']['daemon_cpu_s']:.0f} s.", "",
             "| figure | value |", "|---|---|"]
    rows = [("frames (slots logged)", acc["frames"]), ("presented / dropped", f"{acc['presented']} / {acc['dropped']}"),
            ("device plug-ins (host builds)", len(res["device_instances"])), ("faults", len(res["faults"])),
            ("pulses on the wire (edge logs)", acc["edges_on_wire"]), ("pulses logged ACKED", acc["acked"]),
            ("ACKED with their edge", acc["acked_with_edge"]),
            ("ACKED without an edge", acc["acked_without_edge_count"]),
            ("edges without an ACKED frame", f"{acc['edges_without_ack_count']}: {acc['edges_without_ack_by_cause']}"),
            ("unaccounted (presented, outcome not final)", acc["unaccounted"]),
            ("edges the device's HEARTBEAT count says fired, frame unknown", dc.get("edges_unattributed", "–")),
            ("pulses that waited for the write lock / contended (not sent)",
             f"{dc.get('pulse_lock_waits', '–')} / {dc.get('pulses_contended', '–')}"),
            ("edge − present, median / p99 / max (ms)", _trio(acc["edge_minus_present"])),
            ("edge − pulse write, median / p99 / max (ms)", _trio(acc["edge_minus_send"])),
            (f"edges later than {acc['max_pulse_delay_ms']} ms after present / after the write",
             f"{acc['late_vs_present']} / {acc['late_vs_send']}"),
            ("ACK time mapping error (clock sync), median / p99 / max (ms)", _trio(acc["ack_mapping_error"])),
            ("RSS daemon start / end / max (MB)", _rss(res["rss"]["daemon"])),
            ("RSS content process start / end / max (MB)", _rss(res["rss"]["content"])),
            ("after kill -9", f"integrity_check {res['integrity']['integrity_check']}, "
                              f"{res['integrity']['frames_readable']} frames read read-only")]
    lines += [f"| {k} | {v} |" for k, v in rows]
    lines += ["", "Pulse outcome of every presented frame (`frames.pulse_status`):", "",
              "| status | frames |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in acc["pulse_status"].items()]
    lines += ["", "| fault | n | should raise | raised | detection median / max (ms) | > 500 ms | "
              "reconnect max (ms) | frames not ACKED |", "|---|---|---|---|---|---|---|---|"]
    for kind, v in res["detection"]["by_kind"].items():
        lines.append(f"| {kind} | {v['faults']} | {v['expected_event'] or '–'} ({v['due']}) | {v['detected']} | "
                     f"{_ms(v['median_ms'])} / {_ms(v['max_ms'])} | {v['over_target']} | "
                     f"{_ms(v['reconnect_max_ms'])} | {v['frames_not_acked']} |")
    return "\n".join(lines)


def _trio(s: dict) -> str:
    return f"{s['median_ms']:.3f} / {s['p99_ms']:.3f} / {s['max_ms']:.3f}" if s.get("n") else "–"


def _rss(r: dict) -> str:
    return f"{r['start_mb']} / {r['end_mb']} / {r['max_mb']}" if r.get("samples") else "–"
