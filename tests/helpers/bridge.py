"""Sync-device helpers: run pulses like the loop, the C firmware's host binary (build, run), a fake USB backend.

:class:`FakeBackend` is a ``usb.backend.IBackend`` serving :class:`FakeUsbDevice`
objects whose bulk endpoints carry the bytes of a simulated sync device
(``SimTransport``), so pyusb's real core runs on top of it.
"""

from __future__ import annotations

import array
import errno
import shutil
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace

import usb.backend
import usb.core

from conftest import require, require_program
from firmware_bridge.transports.sim import SimTransport

VID, PID = 0x16C0, 0x05DC
#: SyncClient options for tests of anything but lateness: on a loaded machine a pulse may reach the
#: device more than the default 4 ms late and be refused (LATE); these tests want it emitted
LENIENT = {"max_pulse_delay_ms": 1000.0}



def wait_for(cond, timeout_s: float = 5.0) -> bool:
    """Poll ``cond`` until it holds or ``timeout_s`` passes; whether it held (``cond`` runs once per poll)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if cond():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.005)


def run_frames(client, n: int, period_s: float = 1 / 120, first: int = 0, photodiode: bool = False) -> list[int]:
    """Send ``n`` pulses at ``period_s`` like the rig loop; return the present times (ns)."""
    presents = []
    for i in range(first, first + n):
        t = time.monotonic_ns()
        if photodiode:
            client.on_present(i % 2 == 0, t)
            presents.append(t)
        client.send_pulse(i)
        time.sleep(period_s)
    return presents


def accounted(client) -> int:
    """send_pulse calls whose outcome is final: not sent (immediate), ACKed, or missing (later)."""
    c = client.counters()
    not_sent = sum(v for k, v in c.items() if k.startswith("pulses_") and k != "pulses_sent")
    return not_sent + c["acked"] + sum(v for k, v in c.items() if k.startswith("missing_"))


FW_DIR = Path(__file__).resolve().parents[2] / "firmware_bridge" / "firmware"
FW_HOST = FW_DIR / "build" / "vpigeon-fw-host"


def build_fw_host() -> Path:
    """``make host`` (incremental); skip locally / fail in CI without a C toolchain."""
    require_program("make", "apt-get install -y make")
    require("a C compiler (cc)", shutil.which("cc") is not None or shutil.which("gcc") is not None,
            "apt-get install -y gcc")
    build = subprocess.run(["make", "-C", str(FW_DIR), "host"], capture_output=True, text=True, timeout=120)
    assert build.returncode == 0, build.stdout + build.stderr
    assert FW_HOST.exists()
    return FW_HOST


class FwHost:
    """A running vpigeon-fw-host; ``path`` is its pty, ``edges()`` its sync-pin edge log."""

    def __init__(self, binary: Path, edges: Path, *args: str):
        self.edges_path = edges
        self.proc = subprocess.Popen([str(binary), "--edges", str(edges), *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/"), self.proc.stderr.read()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        return self.proc.wait(5)

    def edges(self) -> list[tuple[int, int]]:
        rows = [line.split(",") for line in self.edges_path.read_text().split()]
        return [(int(t), int(level)) for t, level in rows]
def endpoint(address: int, attributes: int = 0x02) -> SimpleNamespace:
    return SimpleNamespace(bLength=7, bDescriptorType=5, bEndpointAddress=address, bmAttributes=attributes,
                           wMaxPacketSize=64, bInterval=0, bRefresh=0, bSynchAddress=0, extra_descriptors=[])


class FakeUsbDevice:
    """One enumerated USB device: descriptors, state, and a simulated sync device behind its endpoints."""

    def __init__(self, serial: str, address: int, sim_url: str = "sim://", endpoints=None):
        self.desc = SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0xFF, bDeviceSubClass=0, bDeviceProtocol=0,
            bMaxPacketSize0=64, idVendor=VID, idProduct=PID, bcdDevice=0x0100, iManufacturer=1, iProduct=2,
            iSerialNumber=3, bNumConfigurations=1, address=address, bus=1, port_number=address, port_numbers=(address,),
            speed=3)
        self.config = SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=32, bNumInterfaces=1,
                                      bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80, bMaxPower=50,
                                      extra_descriptors=[])
        self.endpoints = endpoints if endpoints is not None else [endpoint(0x01), endpoint(0x81)]
        self.interface = SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0,
                                         bNumEndpoints=len(self.endpoints), bInterfaceClass=0xFF,
                                         bInterfaceSubClass=0, bInterfaceProtocol=0, iInterface=0,
                                         extra_descriptors=[])
        self.strings = {1: "vpigeon", 2: "sync device", 3: serial}
        self.sim = SimTransport(sim_url)
        self.present, self.kernel_driver, self.wedged = True, True, False
        self.active_config, self.claimed, self.resets, self.opens = 0, set(), 0, 0


class FakeBackend(usb.backend.IBackend):
    def __init__(self, *devices: FakeUsbDevice):
        self.devices = list(devices)

    def _check(self, handle) -> FakeUsbDevice:
        if not handle.present:
            raise usb.core.USBError("No such device (it may have been disconnected)", -4, errno.ENODEV)
        return handle

    def enumerate_devices(self):
        return [d for d in self.devices if d.present]

    def get_device_descriptor(self, dev):
        return dev.desc

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(config)
        return dev.config

    def get_interface_descriptor(self, dev, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError((intf, alt))
        return dev.interface

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        return dev.endpoints[ep]

    def open_device(self, dev):
        self._check(dev)
        dev.opens += 1
        if not dev.sim.is_open:
            dev.sim.open()
        return dev  # the handle is the device itself

    def close_device(self, dev_handle):
        pass

    def set_configuration(self, dev_handle, config_value):
        self._check(dev_handle).active_config = config_value

    def get_configuration(self, dev_handle):
        return self._check(dev_handle).active_config

    def claim_interface(self, dev_handle, intf):
        self._check(dev_handle).claimed.add(intf)

    def release_interface(self, dev_handle, intf):
        dev_handle.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle, intf):
        return self._check(dev_handle).kernel_driver

    def detach_kernel_driver(self, dev_handle, intf):
        self._check(dev_handle).kernel_driver = False

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        dev = self._check(dev_handle)
        assert ep == 0x01 and intf == 0 and intf in dev.claimed
        if not dev.wedged:
            dev.sim.write(bytes(data))
        return len(data)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        dev = self._check(dev_handle)
        assert ep == 0x81 and intf in dev.claimed
        got = b"" if dev.wedged else dev.sim.read(timeout / 1000, len(buff))
        if not got:
            if dev.wedged:
                time.sleep(timeout / 1000)
            raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)
        buff[: len(got)] = array.array("B", got)
        return len(got)

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        dev = self._check(dev_handle)
        assert bmRequestType == 0x80 and bRequest == 6 and wValue >> 8 == 3  # GET_DESCRIPTOR(STRING)
        index = wValue & 0xFF
        if index == 0:
            payload = bytes((4, 3, 0x09, 0x04))  # LANGID en-US
        else:
            text = dev.strings[index].encode("utf-16-le")
            payload = bytes((2 + len(text), 3)) + text
        n = min(len(data), len(payload))
        data[:n] = array.array("B", payload[:n])
        return n

    def reset_device(self, dev_handle):
        dev = self._check(dev_handle)
        dev.resets += 1
        dev.wedged = False
        dev.sim.device.reboot(time.monotonic_ns())

    def clear_halt(self, dev_handle, ep):
        pass
