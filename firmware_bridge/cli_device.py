"""``vpigeon device``: list sync devices, ping one, or serve a virtual one on a pty.

::

    vpigeon device list [--json]
    vpigeon device ping --url URL [--count N] [--json]
    vpigeon device info --url URL [--json]
    vpigeon device virtual [--kind sim|host|simavr] [--url sim://...] [-- ARGS for the binary]
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import statistics
import subprocess
import threading
import time
from pathlib import Path

from vpigeon.cliutil import ArgumentParser
from vpigeon.errors import DeviceError

FIRMWARE_DIR = Path(__file__).resolve().parent / "firmware"
_BINARIES = {"host": ("vpigeon-fw-host", "host", ("cc", "make")),
             "simavr": ("vpigeon-simavr", "simavr", ("cc", "make", "avr-gcc"))}


def _parser() -> ArgumentParser:
    p = ArgumentParser(prog="vpigeon device", description="The sync-pulse / photodiode device.")
    sub = p.add_subparsers(dest="action", required=True)
    ls = sub.add_parser("list", help="serial ports and USB devices present (VID/PID/serial/port)")
    ls.add_argument("--json", action="store_true")
    ping = sub.add_parser("ping", help="PING/PONG round trips and the clock offset")
    ping.add_argument("--url", required=True, help="transport URL, e.g. serial:///dev/ttyACM0 or sim://")
    ping.add_argument("--count", type=int, default=20)
    ping.add_argument("--json", action="store_true")
    info = sub.add_parser("info", help="INFO, CONFIG_ACK, a HEARTBEAT and the link counters of one device")
    info.add_argument("--url", required=True)
    info.add_argument("--json", action="store_true")
    virt = sub.add_parser("virtual", help="serve a virtual device on a pty until stopped")
    virt.add_argument("--kind", choices=("sim", "host", "simavr"), default="sim",
                      help="sim: the Python device; host: the C firmware's host build; simavr: the AVR ELF in simavr")
    virt.add_argument("--url", default="sim://", help="for --kind sim: sim:// URL with device and fault parameters")
    virt.add_argument("extra", nargs="*", help="arguments passed to the host/simavr binary (after --)")
    return p


def check_local_port(url: str) -> None:
    """Fail at once when a serial URL names a device path that does not exist.

    (The transport itself retries until the connect timeout, which is right for
    a device being plugged in, but not for a typo.) URLs that find the port by
    ``serial_number=`` and non-serial schemes pass unchecked.

    Raises
    ------
    DeviceError
        Naming the missing path, with the command that lists the ports.
    """
    from urllib.parse import urlsplit

    from firmware_bridge.transports import query_params
    split = urlsplit(url)
    if url.startswith("/"):
        path = url.split("?", 1)[0]
    elif split.scheme == "serial" and split.path and "serial_number" not in query_params(url):
        path = split.path
    else:
        return
    if not os.path.exists(path):
        raise DeviceError(f"sync device {url}: {path} does not exist",
                          hint="`vpigeon device list` shows the serial ports present; check the cable "
                               "and the udev rule (/dev/vpigeon-sync)")


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv[1:])
    if getattr(args, "url", None) and args.action in ("ping", "info"):
        check_local_port(args.url)
    if args.action == "list":
        return _cmd_list(args)
    if args.action == "ping":
        return _cmd_ping(args)
    if args.action == "info":
        return _cmd_info(args)
    return _cmd_virtual(args)


# --- list -------------------------------------------------------------------
def _by_id_links() -> dict[str, str]:
    """Real device path -> its /dev/serial/by-id/... symlink."""
    root = Path("/dev/serial/by-id")
    if not root.is_dir():
        return {}
    return {os.path.realpath(link): str(link) for link in root.iterdir()}


def list_serial_ports() -> list[dict]:
    from serial.tools import list_ports

    by_id = _by_id_links()
    return [{"kind": "serial", "port": i.device, "by_id": by_id.get(os.path.realpath(i.device)),
             "vid": f"{i.vid:04x}" if i.vid is not None else None, "pid": f"{i.pid:04x}" if i.pid is not None else None,
             "serial": i.serial_number, "description": i.description} for i in list_ports.comports()]


def list_usb_devices(backend=None) -> list[dict]:
    import usb.core

    try:
        devices = list(usb.core.find(find_all=True, backend=backend))
    except usb.core.NoBackendError:
        return []
    out = []
    for d in devices:
        try:
            serial = d.serial_number
        except (usb.core.USBError, ValueError, NotImplementedError):
            serial = None  # needs permission (udev rule) or has no string descriptor
        out.append({"kind": "usb", "vid": f"{d.idVendor:04x}", "pid": f"{d.idProduct:04x}", "serial": serial,
                    "bus": d.bus, "address": d.address,
                    "url": f"usb://{d.idVendor:04x}:{d.idProduct:04x}" + (f"/{serial}" if serial else "")})
    return out


def _cmd_list(args) -> int:
    rows = list_serial_ports() + list_usb_devices()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    if not rows:
        print("no serial ports or USB devices found (try `vpigeon device virtual` for a virtual one)")
    for r in rows:
        ident = f"{r['vid'] or '----'}:{r['pid'] or '----'} serial={r['serial'] or '-'}"
        where = r.get("by_id") or r.get("port") or f"bus {r['bus']} addr {r['address']} {r['url']}"
        print(f"{r['kind']:6s} {ident:32s} {where}  {r.get('description') or ''}".rstrip())
    return 0


# --- ping -------------------------------------------------------------------
def ping_report(url: str, count: int) -> dict:
    """Connect to ``url``, do ``count`` round trips, return the figures (µs)."""
    from firmware_bridge.host import SyncClient

    with SyncClient(url, ping_interval_s=3600) as client:
        samples = client.ping(count)
        cs = client.clock_sync
        info = client.info
        rtts = sorted(s.rtt_ns / 1e3 for s in samples)
        offs = [s.offset_ns / 1e3 for s in samples]
        report = {
            "url": url, "device_id": info.device_id, "firmware": f"{info.fw_major}.{info.fw_minor}.{info.fw_patch}",
            "proto_version": info.proto_version, "sent": count, "received": len(samples),
            "rtt_us": {"min": rtts[0], "p50": statistics.median(rtts),
                       "p99": rtts[min(len(rtts) - 1, int(0.99 * len(rtts)))], "max": rtts[-1]} if rtts else None,
            "offset_us_min_rtt": offs[min(range(len(samples)), key=lambda i: samples[i].rtt_ns)] if samples else None,
            "clock_uncertainty_us": cs.uncertainty_ns / 1e3, "drift_ppm": cs.drift_ppm,
            "round_trips": [{"rtt_us": s.rtt_ns / 1e3, "offset_us": s.offset_ns / 1e3} for s in samples],
        }
    return report


def _cmd_ping(args) -> int:
    if args.count < 1:
        raise DeviceError(f"--count must be at least 1, got {args.count}", hint="give --count N with N >= 1")
    rep = ping_report(args.url, args.count)
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0 if rep["received"] else 1
    print(f"{rep['url']}: device 0x{rep['device_id']:08x}, firmware {rep['firmware']}, protocol {rep['proto_version']}")
    for i, rt in enumerate(rep["round_trips"]):
        print(f"  ping {i:3d}: rtt {rt['rtt_us']:9.1f} us  offset {rt['offset_us']:14.1f} us")
    if rep["rtt_us"]:
        r = rep["rtt_us"]
        print(f"{rep['received']}/{rep['sent']} replies; rtt min {r['min']:.1f} p50 {r['p50']:.1f} "
              f"p99 {r['p99']:.1f} max {r['max']:.1f} us; clock offset {rep['offset_us_min_rtt']:.1f} us "
              f"± {rep['clock_uncertainty_us']:.1f} us")
    return 0 if rep["received"] else 1


# --- info -------------------------------------------------------------------
def info_report(url: str, wait_heartbeat_s: float = 1.5) -> dict:
    """Connect to ``url`` and report what the device says about itself."""
    from dataclasses import asdict

    from firmware_bridge.host import SyncClient

    with SyncClient(url) as client:
        deadline = time.monotonic() + wait_heartbeat_s
        while client.link.last_heartbeat is None and time.monotonic() < deadline:
            time.sleep(0.01)
        hb = client.link.last_heartbeat
        return {"url": url, "info": asdict(client.info), "config_ack": asdict(client.link.config_ack),
                "heartbeat": asdict(hb) if hb else None, "counters": client.counters(),
                "clock": {"uncertainty_us": client.clock_sync.uncertainty_ns / 1e3,
                          "min_rtt_us": client.clock_sync.min_rtt_ns / 1e3}}


def _cmd_info(args) -> int:
    rep = info_report(args.url)
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    i = rep["info"]
    print(f"{rep['url']}: device 0x{i['device_id']:08x}, firmware {i['fw_major']}.{i['fw_minor']}.{i['fw_patch']}, "
          f"protocol {i['proto_version']}, cpu {i['cpu_hz']} Hz, timestamps {i['timestamp_hz']} Hz")
    print("config: " + ", ".join(f"{k}={v}" for k, v in rep["config_ack"].items()))
    if rep["heartbeat"]:
        print("heartbeat: " + ", ".join(f"{k}={v}" for k, v in rep["heartbeat"].items()))
    print("link: " + ", ".join(f"{k}={v}" for k, v in rep["counters"].items() if v))
    print(f"clock: min rtt {rep['clock']['min_rtt_us']:.1f} us, uncertainty {rep['clock']['uncertainty_us']:.1f} us")
    return 0


# --- virtual ----------------------------------------------------------------
def firmware_binary(kind: str) -> Path:
    """Path of the host/simavr binary, (re)built with make when the toolchain is present.

    Raises
    ------
    DeviceError
        When the binary is missing and the toolchain to build it is absent, or the build fails.
    """
    name, target, tools = _BINARIES[kind]
    path = FIRMWARE_DIR / "build" / name
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        if path.exists():
            return path  # prebuilt; cannot check it is up to date
        raise DeviceError(f"cannot build {path}: {', '.join(missing)} not found",
                          hint="apt-get install -y gcc make gcc-avr avr-libc simavr libsimavr-dev libelf-dev")
    build = subprocess.run(["make", "-C", str(FIRMWARE_DIR), target], capture_output=True, text=True)
    if build.returncode != 0 or not path.exists():
        raise DeviceError(f"`make -C {FIRMWARE_DIR} {target}` failed:\n{build.stderr[-2000:]}",
                          hint="fix the build error above, or use --kind sim")
    return path


def _wait_for_signal(child: subprocess.Popen | None = None) -> None:
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        while not stop.wait(0.2):
            if child is not None and child.poll() is not None:
                return
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _print_pty(path: str) -> None:
    """The pty path (first line, for scripts), then the rig-config line that uses it."""
    print(path, flush=True)
    print(f'sync.url = "serial://{path}"   # for the rig config ([sync] url = ...); '
          "Ctrl-C or SIGTERM stops the device", flush=True)


def _cmd_virtual(args) -> int:
    if args.kind == "sim":
        from firmware_bridge.simserve import PtyDeviceServer

        server = PtyDeviceServer(args.url)
        _print_pty(server.path)
        try:
            _wait_for_signal()
        finally:
            server.close()
        return 0
    binary = firmware_binary(args.kind)
    child = subprocess.Popen([str(binary), *args.extra], stdout=subprocess.PIPE, text=True)
    path = child.stdout.readline().strip()
    if not path:
        raise DeviceError(f"{binary} exited with code {child.wait()} before printing its pty path",
                          hint=f"run {binary} by hand to see its error")
    _print_pty(path)
    try:
        _wait_for_signal(child)
    finally:
        if child.poll() is None:
            child.terminate()
        code = child.wait(5)
    return 0 if code in (0, -signal.SIGTERM) else code
