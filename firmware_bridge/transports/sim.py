"""``sim://``: an in-process virtual sync device behind a faulty link.

The device is :class:`firmware_bridge.simdevice.SimDevice`, which speaks the
real wire protocol; this transport moves bytes to and from it in (host
monotonic) time and injects link faults. Everything is driven from the
caller's ``read``/``write`` calls: there is no extra thread.

URL query keys (all optional)
-----------------------------
``latency_us``, ``jitter_us``
    one-way link latency and its std dev (per message, ≥ 0), µs.
``drop``, ``corrupt``, ``duplicate``
    per-byte probabilities (both directions) of losing, flipping, doubling a byte.
``garbage``
    bytes of random noise the device sends after each open, before its first frame.
``disconnect_after``, ``reconnect_ms``
    unplug once the device has received this many good messages; it can be
    opened again (rebooted) ``reconnect_ms`` later (default 300).
``slow_us``, ``rx_queue_frames``
    device processing time per message, and how many messages it buffers;
    ``write`` blocks while the buffer is full (USB flow control).
``display_latency_us``, ``display_jitter_us``
    the simulated display: :meth:`SimTransport.on_present` to photodiode edge.
``offset_us``, ``drift_ppm``, ``seed``
    device clock at boot, its rate error, the random seed.

Threads
-------
The device and its link state are touched only under one lock, by the
thread that reads (``read`` pumps the device) or writes with waiting
(``write``). :meth:`SimTransport.write_nowait` and :meth:`SimTransport.on_present`
-- the loop thread's calls -- take no lock: they append to a deque (atomic
under the GIL) that the next pump takes up, and wake a waiting reader. The
device's timestamps come from the recorded host times, never from when the
pump ran, so a late pump does not move a simulated edge.

The display seam
----------------
The rig calls ``on_present(patch_on, host_ns)`` after each presented frame
(``SyncClient.on_present`` forwards it here and ignores it for real devices,
whose photodiode sees the real screen). A change of the patch state produces a
PHOTODIODE edge ``display_latency_us`` (± jitter) later.
"""

from __future__ import annotations

import random
import threading
import time
from collections import deque
from dataclasses import dataclass

from firmware_bridge.simdevice import SimDevice, SimDeviceParams
from firmware_bridge.transports import DisconnectedError, TransportError, query_params

_INT_KEYS = ("latency_us", "jitter_us", "garbage", "disconnect_after", "reconnect_ms", "slow_us", "rx_queue_frames",
             "display_latency_us", "display_jitter_us", "offset_us", "seed")
_FLOAT_KEYS = ("drop", "corrupt", "duplicate", "drift_ppm")


@dataclass
class LinkFaultCounters:
    """Faults the link injected (the truth the host's counters are checked against)."""

    bytes_dropped: int = 0
    bytes_corrupted: int = 0
    bytes_duplicated: int = 0
    garbage_bytes: int = 0
    disconnects: int = 0


class _MonotonicClock:
    def now_ns(self) -> int:
        return time.monotonic_ns()


def parse_sim_url(url: str) -> dict[str, float]:
    """The numeric parameters of a ``sim://`` URL; raises TransportError on unknown keys."""
    out: dict[str, float] = {}
    for key, value in query_params(url).items():
        try:
            if key in _INT_KEYS:
                out[key] = int(value)
            elif key in _FLOAT_KEYS:
                out[key] = float(value)
            else:
                raise KeyError(key)
        except (KeyError, ValueError):
            raise TransportError(f"bad sim:// parameter {key}={value!r} in {url!r}",
                                 hint=f"known keys: {', '.join(_INT_KEYS + _FLOAT_KEYS)}") from None
    return out


class SimTransport:
    """A :class:`~firmware_bridge.transports.Transport` to a :class:`SimDevice`.

    Parameters
    ----------
    url : str
        ``sim://?key=value&...`` (module docstring).
    clock : object with ``now_ns()``, optional
        Host monotonic clock (waits are in real time; a fake clock that a
        test advances works as long as the test waits for the replies).
    """

    def __init__(self, url: str = "sim://", clock=None):
        self.url = url
        p = parse_sim_url(url)
        self._clock = clock or _MonotonicClock()
        self.latency_ns = int(p.get("latency_us", 0)) * 1000
        self.jitter_ns = int(p.get("jitter_us", 0)) * 1000
        self.p_drop, self.p_corrupt, self.p_dup = p.get("drop", 0.0), p.get("corrupt", 0.0), p.get("duplicate", 0.0)
        self.garbage = int(p.get("garbage", 0))
        self.disconnect_after = int(p.get("disconnect_after", 0))
        self.reconnect_ns = int(p.get("reconnect_ms", 300)) * 1_000_000
        self.faults = LinkFaultCounters()
        self._rng = random.Random(int(p.get("seed", 0)) + 1)
        dev_keys = ("slow_us", "rx_queue_frames", "display_latency_us", "display_jitter_us", "offset_us",
                    "drift_ppm", "seed")
        self.device = SimDevice(SimDeviceParams(**{k: p[k] for k in dev_keys if k in p}), self._clock.now_ns())
        self._cond = threading.Condition()  # guards the device and the link state
        self._wake = _Wake()  # a reader waiting for output
        self._written: deque[tuple[int, bytes]] = deque()  # (host ns, bytes) from write_nowait, lock-free
        self._presents: deque[tuple[bool, int]] = deque()  # (patch_on, host ns) from on_present, lock-free
        self._inbound: deque[tuple[int, bytes]] = deque()
        self._outbound: deque[tuple[int, bytes]] = deque()
        self._last_in_ns = self._last_out_ns = 0
        self._open = False
        self._unplugged_until: int | None = None

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> None:
        with self._cond:
            now = self._clock.now_ns()
            if self._unplugged_until is not None:
                if now < self._unplugged_until:
                    raise DisconnectedError(f"{self.url}: simulated device is unplugged")
                self._unplugged_until = None
                self.device.reboot(now)
            self._open = True
            if self.garbage:
                noise = bytes(self._rng.randrange(256) for _ in range(self.garbage))
                self.faults.garbage_bytes += len(noise)
                self._outbound.append((now, noise))

    def close(self) -> None:
        with self._cond:
            self._open = False
            self._inbound.clear()
            self._outbound.clear()
            self._written.clear()
            self._cond.notify_all()
        self._wake.ring()

    def on_present(self, patch_on: bool, host_ns: int) -> None:
        """Display seam: a frame with the photodiode patch ``patch_on`` was presented at ``host_ns``.

        Lock-free (the loop thread calls it): the next pump hands it to the device.
        """
        self._presents.append((bool(patch_on), host_ns))
        self._wake.ring()

    def _check(self) -> None:
        if self._unplugged_until is not None:
            raise DisconnectedError(f"{self.url}: simulated device was unplugged")
        if not self._open:
            raise DisconnectedError(f"{self.url}: transport is not open")

    def _damage(self, data: bytes) -> bytes:
        if not (self.p_drop or self.p_corrupt or self.p_dup):
            return data
        out, rng, f = bytearray(), self._rng, self.faults
        for b in data:
            r = rng.random()
            if r < self.p_drop:
                f.bytes_dropped += 1
                continue
            if r < self.p_drop + self.p_corrupt:
                b ^= rng.randrange(1, 256)
                f.bytes_corrupted += 1
            out.append(b)
            if rng.random() < self.p_dup:
                out.append(b)
                f.bytes_duplicated += 1
        return bytes(out)

    def _delay_ns(self) -> int:
        return self.latency_ns + (int(abs(self._rng.gauss(0.0, self.jitter_ns))) if self.jitter_ns else 0)

    def _enqueue_in(self, t_ns: int, data: bytes) -> None:
        self._last_in_ns = max(t_ns + self._delay_ns(), self._last_in_ns)
        self._inbound.append((self._last_in_ns, self._damage(data)))

    def _pump(self, now: int) -> None:
        """Deliver due bytes to the device and queue what it says (caller holds the lock).

        Bytes wait here while the device's buffer is full (USB-style flow
        control), so a race between two writers never overruns the device.
        """
        while self._presents:
            patch_on, host_ns = self._presents.popleft()
            self.device.present(patch_on, host_ns)
        while self._written:
            self._enqueue_in(*self._written.popleft())
        while True:
            delivered = self._deliver(now)
            for emit_ns, wire in self.device.step(now):
                self._last_out_ns = max(emit_ns + self._delay_ns(), self._last_out_ns)
                self._outbound.append((self._last_out_ns, self._damage(wire)))
            if not delivered:
                break
        if self.disconnect_after and self.device.rx_frames >= self.disconnect_after:
            self.disconnect_after = 0  # once
            self.unplug(now)
        self._cond.notify_all()

    def _deliver(self, now: int) -> bool:
        delivered = False
        while self._inbound and self._inbound[0][0] <= now:
            due, data = self._inbound[0]
            if self.device.rx_space() < max(1, data.count(0)):
                break
            self._inbound.popleft()
            self.device.receive(data, due)
            delivered = True
        return delivered

    def inject(self, wire: bytes) -> None:
        """Fault injection: the device sends these raw bytes to the host now (after the link latency)."""
        with self._cond:
            self._last_out_ns = max(self._clock.now_ns() + self._delay_ns(), self._last_out_ns)
            self._outbound.append((self._last_out_ns, bytes(wire)))
        self._wake.ring()

    def unplug(self, now: int | None = None) -> None:
        """Pull the cable now: I/O raises DisconnectedError until ``reconnect_ms`` have passed."""
        with self._cond:
            now = self._clock.now_ns() if now is None else now
            self._unplugged_until = now + self.reconnect_ns
            self.faults.disconnects += 1
            self._inbound.clear()
            self._outbound.clear()
            self._written.clear()
            self._cond.notify_all()
        self._wake.ring()

    def hang(self, duration_ms: float) -> None:
        """Fault injection: the device's main loop stalls now for ``duration_ms`` (port stays open)."""
        with self._cond:
            self.device.hang(self._clock.now_ns(), int(duration_ms * 1e6))
        self._wake.ring()

    def reboot(self) -> None:
        """Fault injection: the device resets now with the port open (a USB bridge that stays enumerated)."""
        with self._cond:
            self.device.reboot(self._clock.now_ns())
        self._wake.ring()

    def _next_event_ns(self, until_ns: int) -> int:
        nxt = min(until_ns, max(self.device.next_deadline_ns(), self.device.hung_until_ns))
        if self._inbound and self.device.rx_space() > 0:  # held bytes wait for the device's next step
            nxt = min(nxt, self._inbound[0][0])
        if self._outbound:
            nxt = min(nxt, self._outbound[0][0])
        return nxt

    def _space(self) -> int:
        return self.device.rx_space() - len(self._inbound) - len(self._written)

    def write_nowait(self, data) -> int:
        """Hand ``data`` to the device now if it has room (else 0); lock-free, never waits."""
        if self._unplugged_until is not None or not self._open:
            self._check()
        if self._space() <= 0:
            return 0
        self._written.append((self._clock.now_ns(), bytes(data)))
        self._wake.ring()
        return len(data)

    def write(self, data: bytes) -> None:
        """Send all of ``data``, waiting up to 1 s while the device's buffer is full (USB flow control)."""
        with self._cond:
            self._check()
            deadline = self._clock.now_ns() + 1_000_000_000
            while True:
                now = self._clock.now_ns()
                self._pump(now)
                self._check()
                if self._space() > 0:
                    break
                if now >= deadline:
                    raise DisconnectedError(f"{self.url}: device did not accept data for 1 s")
                self._cond.wait(max(self._next_event_ns(deadline) - now, 20_000) / 1e9)
            self._enqueue_in(now, bytes(data))
        self._wake.ring()

    def read(self, timeout_s: float, max_bytes: int = 4096) -> bytes:
        deadline = self._clock.now_ns() + int(timeout_s * 1e9)
        while True:
            with self._cond:
                self._check()
                now = self._clock.now_ns()
                self._pump(now)
                if self._outbound and self._outbound[0][0] <= now:
                    return self._take(now, max_bytes)
                if now >= deadline:
                    return b""
                wait_ns = max(self._next_event_ns(deadline) - now, 20_000)
            self._wake.wait(wait_ns / 1e9)

    def _take(self, now: int, max_bytes: int) -> bytes:
        out = bytearray()
        while self._outbound and self._outbound[0][0] <= now and len(out) < max_bytes:
            due, data = self._outbound.popleft()
            room = max_bytes - len(out)
            if len(data) > room:
                self._outbound.appendleft((due, data[room:]))
                data = data[:room]
            out += data
        return bytes(out)


class _Wake:
    """Wakes one waiting reader without a shared lock: ``ring`` is one lock release.

    Rings before a ``wait`` are merged; ``wait`` returns True when rung, False on timeout.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()

    def ring(self) -> None:
        if self._lock.locked():
            try:
                self._lock.release()
            except RuntimeError:
                pass  # another thread rang it in between

    def wait(self, timeout_s: float) -> bool:
        return self._lock.acquire(timeout=max(timeout_s, 0.0))
