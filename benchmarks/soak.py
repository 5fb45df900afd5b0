"""``vpigeon bench soak --minutes M``: the rig daemon through a storm of sync-device faults.

``vpigeon run`` runs as a subprocess (so that it can be killed with -9 at the
end, and its RSS and scheduling are its own) at 120 Hz, headless, with the
real-time layout (``[realtime] fifo_priority = 50`` where the OS permits
it), its sync URL a stable symlink to the C firmware host build behind a
byte-corrupting relay (:mod:`benchmarks.soak_device`; host build and relay at
SCHED_FIFO ``--device-fifo``, above every rig thread: they stand in for a
microcontroller and its USB bridge, which are never preempted). Two CPU
burners run beside it. A seeded fault script (:mod:`benchmarks.soak_faults`)
unplugs and replugs the device (a new host build, the symlink repointed),
corrupts bytes on the cable, hangs it (SIGSTOP/SIGCONT) and reboots it
(SIGUSR1). At the end the daemon is killed with SIGKILL and its session log is
checked read-only (:mod:`benchmarks.soak_report`): integrity, pulses on the
wire (every host build's own edge log) against pulses logged as ACKED, every
missing pulse's reason, edge lateness, detection time of each fault, RSS.

Output: a table, ``--json FILE`` (default ``OUT/soak.json``) and, with
``--out DIR``, the session, the edge logs and the daemon's log kept there.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from benchmarks import soak_report
from benchmarks.load import CpuBurners, fifo_permitted
from benchmarks.soak_device import PluggableDevice
from benchmarks.soak_faults import FAULT_KINDS, inject, plan
from benchmarks.soak_table import print_table, targets
from controller.realtime import read_proc_stat
from vpigeon.errors import ConfigError

LOOP_FIFO, DEVICE_FIFO = 50, 70
MAX_PULSE_DELAY_MS = 4.0
#: the sync client's default liveness timeout (three 100 ms heartbeats)
LIVENESS_MS = 300.0
RSS_EVERY_S = 5.0


def _parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="storm length (default 10)")
    p.add_argument("--seconds", type=float, default=None, help="storm length in seconds (overrides --minutes)")
    p.add_argument("--seed", type=int, default=1, help="seeds the fault plan and the bit flips (default 1)")
    p.add_argument("--size", default="1280x720", help="WxH of the headless target (default 1280x720)")
    p.add_argument("--burners", type=int, default=2, help="CPU-burning processes beside the rig (default 2)")
    p.add_argument("--kinds", default=",".join(FAULT_KINDS), help="fault kinds (default all four)")
    p.add_argument("--order", choices=("random", "cycle"), default="random",
                   help="draw each fault's kind, or take --kinds in turn (default random)")
    p.add_argument("--gap-s", default="2:8", help="MIN:MAX seconds between faults (default 2:8)")
    p.add_argument("--durations", choices=("random", "fixed"), default="random",
                   help="fault durations drawn at random, or one per kind (see benchmarks/soak_faults.py)")
    p.add_argument("--bundle", default="", help="runtime bundle (default: the bundled paper-size model)")
    p.add_argument("--fifo", type=int, default=LOOP_FIFO, help="realtime.fifo_priority of the daemon (default 50)")
    p.add_argument("--device-fifo", type=int, default=DEVICE_FIFO,
                   help="SCHED_FIFO of the host build and relay (default 70, above every rig thread)")
    p.add_argument("--kernel-workers", type=int, default=0, metavar="PRIORITY",
                   help="realtime.kernel_workers_priority of the daemon: kworkers at SCHED_FIFO (default 0: off)")
    p.add_argument("--relay", choices=("on", "off"), default="on",
                   help="the byte-corrupting relay between daemon and host build (off: no corrupt faults)")
    p.add_argument("--out", default=None, help="keep the session, edge logs and daemon log in this folder")
    p.add_argument("--json", default=None, help="write the report here (default OUT/soak.json)")
    p.add_argument("--reanalyse", default=None, metavar="SOAK_JSON",
                   help="no run: recompute the report of an earlier run from its JSON and kept logs")
    return p


def _rig_toml(out: Path, link: Path, size: tuple[int, int], seed: int, bundle: str, fifo: int,
              kernel_workers: int = 0) -> Path:
    path = out / "rig.toml"
    path.write_text(f"""
[display]
refresh_hz = 120.0
width_px = {size[0]}
height_px = {size[1]}
target = "headless"
[render]
samples = 0
[model]
bundle = "{bundle}"
[sync]
url = "serial://{link}"
connect_timeout_s = 5.0
require_device = false
max_pulse_delay_ms = {MAX_PULSE_DELAY_MS}
[session]
log_dir = "{out / 'sessions'}"
autostart = true
mode = "generate"
seed = {seed}
[control]
socket = "{out / 'ctl.sock'}"
[realtime]
fifo_priority = {fifo}
kernel_workers_priority = {kernel_workers}
""")
    return path


def _rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return -1


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                _, fields = read_proc_stat(str(d / "stat"))
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def _cpu_s(pid: int) -> float:
    try:
        _, fields = read_proc_stat(f"/proc/{pid}/stat")
    except OSError:
        return -1.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class RssSampler:
    """RSS (kB) of the daemon and of its child processes (the content process) every few seconds."""

    def __init__(self, pid: int, every_s: float = RSS_EVERY_S):
        self.pid, self.every_s = pid, every_s
        self.samples: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-rss", daemon=True)

    def sample(self) -> dict:
        kids = {c: _rss_kb(c) for c in _children(self.pid)}
        s = {"t_ns": time.monotonic_ns(), "daemon_kb": _rss_kb(self.pid), "children_kb": kids}
        self.samples.append(s)
        return s

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            self.sample()

    def __enter__(self) -> "RssSampler":
        self.sample()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)

    def summary(self) -> dict:
        def series(key):
            if key == "daemon":
                return [s["daemon_kb"] for s in self.samples if s["daemon_kb"] > 0]
            return [max(s["children_kb"].values()) for s in self.samples if s["children_kb"]]
        out = {}
        for key in ("daemon", "content"):
            v = series(key)
            out[key] = {"start_mb": round(v[0] / 1024, 1), "end_mb": round(v[-1] / 1024, 1),
                        "max_mb": round(max(v) / 1024, 1), "samples": len(v)} if v else {"samples": 0}
        return out


def _wait_running(sock: Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> dict:
    from controller.control import request
    from vpigeon.errors import VPigeonError
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the daemon exited with {proc.returncode} before its session ran")
        try:
            st = request(sock, "status", timeout_s=2.0)
            if st.get("state") == "running" and st.get("frame", 0) > 0:
                return st
        except VPigeonError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"the daemon's session was not running within {timeout_s} s")


def _storm(device: PluggableDevice, faults, stop_at_ns: int) -> list[dict]:
    start_ns = time.monotonic_ns()
    done = []
    for f in faults:
        if start_ns + int((f.at_s + f.duration_s) * 1e9) > stop_at_ns:
            break
        done.append(inject(device, f, start_ns))
    while time.monotonic_ns() < stop_at_ns:
        time.sleep(0.1)
    return done


def _kill9(proc: subprocess.Popen) -> dict:
    kids = _children(proc.pid)
    cpu = _cpu_s(proc.pid)
    t = time.monotonic_ns()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(Path(f"/proc/{c}").exists() for c in kids):
        time.sleep(0.05)
    survivors = [c for c in kids if Path(f"/proc/{c}/stat").exists() and "(Z)" not in Path(f"/proc/{c}/stat").read_text()]
    for c in survivors:
        os.kill(c, signal.SIGKILL)
    return {"kill_ns": t, "daemon_cpu_s": cpu, "children": kids, "children_left_after_5s": survivors}


def _settings(args) -> dict:
    """What the run is, from the command line (checked before anything starts)."""
    kinds = tuple(k for k in args.kinds.split(",") if k)
    if args.relay == "off" and "corrupt" in kinds:
        raise ConfigError("--relay off cannot corrupt bytes", hint="drop corrupt from --kinds")
    fifo_ok = fifo_permitted(max(args.fifo, args.device_fifo, 1))
    return {"command": " ".join(["vpigeon bench soak", *args.argv]),
            "seconds": args.seconds if args.seconds is not None else args.minutes * 60, "seed": args.seed,
            "size": args.size, "burners": args.burners, "relay": args.relay, "kinds": kinds,
            "fifo": args.fifo if fifo_ok is True else 0, "device_fifo": args.device_fifo if fifo_ok is True else 0,
            "fifo_permitted": fifo_ok, "kernel_workers": args.kernel_workers if fifo_ok is True else 0}


def run(args) -> dict:
    """Run the storm; returns the run's facts (what :func:`analyse` reads)."""
    from firmware_bridge.cli_device import firmware_binary
    run_ = _settings(args)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    gap = tuple(float(v) for v in args.gap_s.split(":"))
    out = (Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vpigeon-soak-"))).resolve()
    out.mkdir(parents=True, exist_ok=True)
    link = out / "ttyVPIGEON"
    faults = plan(run_["seconds"], args.seed, run_["kinds"], args.order, gap, durations=args.durations)
    cfg = _rig_toml(out, link, size, args.seed, args.bundle, run_["fifo"], run_["kernel_workers"])
    load0 = os.getloadavg()
    with PluggableDevice(firmware_binary("host"), out, link, run_["device_fifo"], args.seed,
                         args.relay == "on") as device, CpuBurners(args.burners):
        device.plug()
        with open(out / "daemon.log", "w") as log:
            proc = subprocess.Popen([sys.executable, "-m", "vpigeon.cli", "--log-level", "info", "run",
                                     "--config", str(cfg)], stdout=log, stderr=subprocess.STDOUT)
        try:
            _wait_running(out / "ctl.sock", proc)
            with RssSampler(proc.pid) as rss:
                done = _storm(device, faults, time.monotonic_ns() + int(run_["seconds"] * 1e9))
                rss.sample()
            killed = _kill9(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        device.close()
    (session,) = sorted((out / "sessions").glob("*.sqlite"))
    run_.update(out=str(out), session=str(session), faults=done, kill=killed, rss=rss.summary(),
                device_instances=[i.as_dict() for i in device.instances],
                machine={"cpus": os.cpu_count(), "loadavg_start": load0, "loadavg_end": os.getloadavg(),
                         "platform": platform.platform(), "python": platform.python_version()})
    return run_


def analyse(run_: dict) -> dict:
    """The report of a run: its facts plus the accounting of its session and edge logs (read-only)."""
    from controller.session_read import read_events, read_frames, read_meta
    session = Path(run_["session"])
    integrity = soak_report.integrity(session)  # first, before any other reader
    frames, events, meta = read_frames(session), read_events(session), read_meta(session)
    edges = soak_report.read_edges(run_["device_instances"])
    res = {**run_, "integrity": integrity,
           "accounting": soak_report.account(frames, edges, run_["faults"], MAX_PULSE_DELAY_MS),
           "detection": soak_report.detection(run_["faults"], events, LIVENESS_MS, frames),
           "device_counters": meta.get("device_counters"), "realtime": meta.get("realtime"),
           "clean_end": "log_stats" in meta}
    res["targets"] = targets(res)
    return res


#: what :func:`run` records; ``--reanalyse`` keeps these from the JSON and recomputes the rest
RUN_KEYS = ("command", "seconds", "seed", "size", "burners", "relay", "kinds", "fifo", "device_fifo",
            "fifo_permitted", "out", "session", "faults", "kill", "rss", "device_instances", "machine")


def main(argv: list[str]) -> int:
    args = _parser(argv[0] if argv else "soak").parse_args(argv[1:])
    args.argv = list(argv[1:])
    if args.reanalyse:
        old = json.loads(Path(args.reanalyse).read_text())
        res = analyse({k: old[k] for k in RUN_KEYS if k in old})
        path = Path(args.json) if args.json else Path(args.reanalyse)
    else:
        res = analyse(run(args))
        path = Path(args.json) if args.json else Path(res["out"]) / "soak.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1, default=str))
    print_table(res)
    print(f"report: {path}" + ("" if args.out or args.reanalyse else
                               f" (session, edge logs and daemon log in {res['out']}; --out DIR keeps them there)"))
    return 0


if __name__ == "__main__":
    sys.exit(main(["soak", *sys.argv[1:]]))
