"""The tracker process: the mocap stream is read in its own process, off the real-time path.

Why a process (and not a thread of the content process, its only consumer):
the source blocks in a library call (``pull_sample``) and wakes 100-500 times
a second; in its own process it neither waits for the content process's GIL
nor holds it, so the receive time it stamps is when the sample really
arrived, the content's slot computation is never delayed by it, and a source
that hangs or crashes (a native library) takes nothing else down. The
handover is one :class:`controller.tracking.buffer.SampleBuffer` in a
``memfd``: the content process maps the same memory and reads the newest
sample with a seqlock (no lock, no wait, no syscall), right before it computes
a slot.

:class:`TrackerProcess` (the daemon's side) starts ``python -m
controller.tracking.proc MEMFD SOCKET_FD``, sends the settings, and waits for
``("ready", info)``: the stream is open and has 7 channels at a nominal rate
within the configured range; or ``("error", message, hint)``, raised as a
:class:`vpigeon.errors.TrackingError` (a URL that cannot connect, the wrong
channel count or rate). Then the child reads samples, screens them
(:class:`controller.tracking.screen.SampleScreen`: rejections counted) and
publishes the accepted ones, until the parent sends ``("close",)`` or goes away.
"""

from __future__ import annotations

import mmap
import os
import sys
import time
from multiprocessing.connection import Connection

from controller import child_proc
from controller.tracking.buffer import SampleBuffer, buffer_nbytes
from controller.tracking.source import CHANNELS
from vpigeon.errors import TrackingError

_POLL_S = 0.05


class TrackerProcess:
    """The daemon's handle on the tracker process.

    Parameters
    ----------
    settings : dict
        ``url``, ``units``, ``quaternion``, ``max_speed_mm_s``, ``jump_floor_mm``,
        ``connect_timeout_s``, ``min_rate_hz``, ``max_rate_hz``, ``rotation`` (3x3 list),
        ``translation_mm`` (3 list).
    realtime : dict or None
        ``{"priority": loop priority}``: the child takes the ``tracking`` role.

    Attributes
    ----------
    fd : int
        The buffer's memfd (passed to the content process).
    buffer : SampleBuffer
        This process's view of it.
    info : dict
        The stream's description (name, channels, rate_hz, ...).
    transform : dict
        The mocap -> world transform it applies (``rotation``, ``translation_mm``, ``calibrated``).
    """

    def __init__(self, settings: dict, realtime: dict | None = None):
        self.url = settings["url"]
        self.transform = {"rotation": settings["rotation"], "translation_mm": settings["translation_mm"],
                          "calibrated": bool(settings.get("calibrated", True))}
        self.fd = os.memfd_create("vpigeon-tracking", os.MFD_CLOEXEC)
        os.ftruncate(self.fd, buffer_nbytes())
        self._map = mmap.mmap(self.fd, buffer_nbytes())
        self.buffer = SampleBuffer(self._map)
        self.proc, self.conn = child_proc.spawn("controller.tracking.proc", (self.fd,))
        try:
            self.conn.send((settings, realtime))
            self.info = self._ready(float(settings.get("connect_timeout_s", 5.0)) + 30.0)
        except BaseException:
            self.close()
            raise

    def _ready(self, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.conn.poll(0.2):
                try:
                    reply = self.conn.recv()
                except (EOFError, OSError):
                    break
                if reply[0] == "ready":
                    return reply[1]
                raise TrackingError(reply[1], hint=reply[2])
            if self.proc.poll() is not None:
                break
        raise TrackingError(f"tracker for {self.url}: the tracker process ended or did not answer within "
                            f"{timeout_s:g} s (exit {self.proc.poll()})",
                            hint="see the log above for its error; check tracking.url")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def counters(self) -> dict:
        """The tracker's counters (received, accepted, rejected by reason, ...)."""
        return self.buffer.counters()

    def close(self) -> None:
        """Stop the child (``close``, then SIGKILL after 2 s) and free the buffer."""
        child_proc.stop(self.proc, self.conn)
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


# -- the child ------------------------------------------------------------------------------
def check_stream(url: str, info: dict, min_rate_hz: float, max_rate_hz: float) -> None:
    """Refuse a stream with the wrong channel count or a nominal rate outside the range."""
    if int(info.get("channels", -1)) != CHANNELS:
        raise TrackingError(f"{url}: the stream {info.get('name')!r} has {info.get('channels')} channels; "
                            f"the tracker reads {CHANNELS} (x, y, z, then the orientation quaternion)",
                            hint="stream one rigid body's position and quaternion (7 channels)")
    rate = float(info.get("rate_hz", 0.0))
    if not min_rate_hz <= rate <= max_rate_hz:
        raise TrackingError(f"{url}: the stream's nominal rate is {rate:g} Hz, outside "
                            f"{min_rate_hz:g}..{max_rate_hz:g} Hz (tracking.min_rate_hz/max_rate_hz)",
                            hint="set the mocap system's stream rate (100-500 Hz), or widen the range in "
                                 "the rig config if the rate is right")


class _Tracker:
    """Child side: one source, one screen, one buffer."""

    def __init__(self, conn: Connection, buffer: SampleBuffer):
        from controller.tracking.poses import RigidTransform
        from controller.tracking.screen import SampleScreen
        from controller.tracking.source import open_source
        self.conn, self.buffer = conn, buffer
        s, realtime = conn.recv()
        if realtime:
            from controller.realtime import apply_role
            apply_role("tracking", realtime.get("priority", 0))
        self.screen = SampleScreen(RigidTransform(s["rotation"], s["translation_mm"]), s["units"],
                                   s["quaternion"], s["max_speed_mm_s"], s["jump_floor_mm"])
        self.source = open_source(s["url"])
        info = self.source.open(float(s["connect_timeout_s"]))
        check_stream(s["url"], info, float(s["min_rate_hz"]), float(s["max_rate_hz"]))
        buffer.set_counter("writer_pid", os.getpid())
        buffer.set_counter("connected", 1)
        self.last_index = None
        conn.send(("ready", info))

    def run(self) -> None:
        while not self.conn.poll(0):
            sample = self.source.read(_POLL_S)
            if sample is not None:
                self.take(sample)
        self.source.close()

    def take(self, sample) -> None:
        buffer = self.buffer
        buffer.count("received")
        if self.last_index is not None and sample.index > self.last_index + 1:
            buffer.count("source_gaps", sample.index - self.last_index - 1)
        self.last_index = sample.index
        rejected = self.screen.check(sample)
        if rejected is not None:
            buffer.count(rejected)
            return
        buffer.publish(sample.index, sample.device_ns, sample.receive_ns, self.screen.world)
        buffer.count("accepted")


def main(argv: list[str]) -> int:
    fd, sock_fd = (int(a) for a in argv)
    buffer = SampleBuffer(mmap.mmap(fd, buffer_nbytes()))
    conn = Connection(sock_fd)
    try:
        tracker = _Tracker(conn, buffer)
    except TrackingError as exc:
        conn.send(("error", str(exc), exc.hint))
        return 2
    except Exception as exc:  # a source's library failed: say so, do not hang the daemon
        conn.send(("error", f"tracker: {type(exc).__name__}: {exc}", "check tracking.url"))
        return 2
    try:
        tracker.run()
    except (EOFError, OSError):
        pass  # the daemon went away
    finally:
        buffer.set_counter("connected", 0)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
