"""The sync devices a benchmark run talks to: ``sim://`` or the host-build firmware on a pty."""

from __future__ import annotations

import contextlib
import os
import subprocess
from typing import Iterator

from vpigeon.errors import DeviceError

#: the simulated device of the rig demo: display 4 ms (+- 0.2 ms) behind present
SIM_URL = "sim://?display_latency_us=4000&display_jitter_us=200&seed=1"
DEVICE_KINDS = ("sim", "host")


#: SCHED_FIFO priority of the host build: it stands in for the sync microcontroller, which is never
#: preempted by the rig PC's other work (an ordinary-priority host build misses pulse deadlines under load)
DEVICE_FIFO_PRIORITY = 45


def _like_a_microcontroller(pid: int) -> None:
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(DEVICE_FIFO_PRIORITY))
    except OSError:
        pass  # not permitted: it runs at ordinary priority (the JSON records the load)


@contextlib.contextmanager
def device_url(kind: str) -> Iterator[str]:
    """Yield a sync URL for ``kind`` (``"sim"`` or ``"host"``); a ``host`` firmware is stopped after.

    ``host`` runs ``firmware_bridge/firmware/build/vpigeon-fw-host`` (built with
    make when the toolchain is present); the binary prints its pty path on
    its first stdout line.
    """
    if kind == "sim":
        yield SIM_URL
        return
    if kind != "host":
        raise DeviceError(f"bench device {kind!r} is not one of {', '.join(DEVICE_KINDS)}",
                          hint="use --device sim or --device host")
    from firmware_bridge.cli_device import firmware_binary
    binary = firmware_binary("host")
    proc = subprocess.Popen([str(binary)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    _like_a_microcontroller(proc.pid)
    try:
        path = proc.stdout.readline().strip()
        if not path.startswith("/"):
            raise DeviceError(f"{binary} did not print a pty path (got {path!r})",
                              hint="rebuild it: make -C firmware_bridge/firmware host")
        yield path
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
