"""``sim://`` trackers: a live bird made of a path or a recorded trial, with a lab stream's faults.

=====================================================  =====================================
URL                                                    the live bird
=====================================================  =====================================
``sim://circle?radius_mm=300&period_s=8``              walks a circle (counter-clockwise;
                                                       ``center_mm=x,y``, ``phase_deg``: where
                                                       it starts on it, 0 = +x of the centre)
``sim://still?x_mm=400&y_mm=0&heading_deg=180``        stands still
``sim:///data/trial.npz?segment=body``                 replays a mocap container (``.npz``,
                                                       its ``world_pos_mm``/``world_rot``; BVH
                                                       and C3D: ``vpigeon convert`` first)
=====================================================  =====================================

Common parameters (query keys): ``rate_hz`` (100-500, default 200),
``latency_ms`` (capture -> arrival, default 2), ``jitter_ms`` (extra arrival
delay, half-normal, default 0.5), ``dropout`` (probability a sample never
arrives, default 0), ``seed``; the stream's frame: ``units`` (``mm`` or ``m``),
``mocap_yaw_deg`` and ``mocap_offset_mm=x,y,z`` (the mocap frame's yaw and
origin in the world, so ``vpigeon calibrate tracking`` has something to find);
faults for tests: ``nan``, ``swap`` (a marker swap: the pose jumps by
``swap_mm``), ``backwards`` (a capture time 50 ms in the past), each a
probability per sample; ``channels`` (send this many values instead of 7).

The schedule of samples (which arrive, when, with which pose) is a pure
function of the URL and the start time (:meth:`SimSource.schedule`), so tests
check its statistics without waiting; :meth:`SimSource.read` sleeps until each
arrival on the host monotonic clock.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np

from controller.tracking.poses import quat_from_rotmat, quat_multiply
from controller.tracking.source import RawSample, query
from vpigeon.errors import TrackingError

_RANGES = {"rate_hz": (100.0, 500.0), "latency_ms": (0.0, 1000.0), "jitter_ms": (0.0, 1000.0),
           "dropout": (0.0, 0.99), "nan": (0.0, 1.0), "swap": (0.0, 1.0), "backwards": (0.0, 1.0)}
_DEFAULTS = {"rate_hz": 200.0, "latency_ms": 2.0, "jitter_ms": 0.5, "dropout": 0.0, "nan": 0.0,
             "swap": 0.0, "backwards": 0.0}
_BACKWARDS_NS = 50_000_000


class SimSource:
    """A simulated mocap stream (see the module table).

    Parameters
    ----------
    url : str
        ``sim://KIND?...`` or ``sim:///PATH.npz?...``.
    """

    def __init__(self, url: str):
        self.url = url
        parts = urlsplit(url)
        self.params = query(url)
        self.p = {key: self._number(key, default) for key, default in _DEFAULTS.items()}
        self.seed = int(self._number("seed", 0))
        self.swap_mm = self._number("swap_mm", 200.0)
        self.channels = int(self._number("channels", 7))
        self.scale = {"mm": 1.0, "m": 1e-3}.get(self.params.get("units", "mm"))
        if self.scale is None:
            raise TrackingError(f"{url}: units={self.params['units']!r} is not mm or m")
        yaw = math.radians(self._number("mocap_yaw_deg", 0.0))
        self._mocap_q = np.array([math.cos(-yaw / 2), 0.0, 0.0, math.sin(-yaw / 2)])
        self._mocap_R = np.array([[math.cos(yaw), math.sin(yaw), 0.0], [-math.sin(yaw), math.cos(yaw), 0.0],
                                  [0.0, 0.0, 1.0]])
        self._mocap_offset = self._vector("mocap_offset_mm", 3, (0.0, 0.0, 0.0))
        self.path = self._make_path(parts)
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        self._t0_ns = None
        self._i = 0
        self._last_arrival = 0

    # -- parameters -----------------------------------------------------------------------
    def _number(self, key: str, default: float) -> float:
        if key not in self.params:
            return float(default)
        try:
            value = float(self.params[key])
        except ValueError:
            raise TrackingError(f"{self.url}: {key}={self.params[key]!r} is not a number") from None
        lo, hi = _RANGES.get(key, (-math.inf, math.inf))
        if not (math.isfinite(value) and lo <= value <= hi):
            raise TrackingError(f"{self.url}: {key}={value:g} is outside {lo:g}..{hi:g}",
                                hint="see controller/tracking/sim.py for the sim:// parameters")
        return value

    def _vector(self, key: str, n: int, default) -> np.ndarray:
        text = self.params.get(key)
        if text is None:
            return np.array(default, dtype=np.float64)
        try:
            values = np.array([float(v) for v in text.split(",")])
        except ValueError:
            values = np.zeros(0)
        if values.shape != (n,) or not np.all(np.isfinite(values)):
            raise TrackingError(f"{self.url}: {key}={text!r} must be {n} comma-separated numbers")
        return values

    def _make_path(self, parts):
        kind = parts.netloc
        if kind == "circle":
            return _Circle(self._number("radius_mm", 300.0), self._number("period_s", 8.0),
                           self._vector("center_mm", 2, (0.0, 0.0)), self._number("height_mm", 100.0),
                           math.radians(self._number("phase_deg", 0.0)))
        if kind == "still":
            return _Still(self._number("x_mm", 400.0), self._number("y_mm", 0.0),
                          math.radians(self._number("heading_deg", 180.0)), self._number("height_mm", 100.0))
        if kind == "" and parts.path:
            return _Recording(Path(unquote(parts.path)), self.params.get("segment", "body"),
                              self._vector("center_mm", 2, (0.0, 0.0)))
        raise TrackingError(f"{self.url}: unknown sim:// tracker {kind!r}",
                            hint="use sim://circle, sim://still or sim:///PATH/trial.npz")

    # -- the TrackingSource seam -------------------------------------------------------------
    def open(self, timeout_s: float = 5.0) -> dict:
        """Start the stream now; returns its description."""
        self._t0_ns = time.monotonic_ns()
        self._i, self._last_arrival = 0, self._t0_ns
        return {"name": self.url, "channels": self.channels, "rate_hz": self.p["rate_hz"],
                "units": self.params.get("units", "mm"), "source": "sim"}

    def read(self, timeout_s: float) -> RawSample | None:
        """The next sample once it has arrived (sleeps until then), or None after ``timeout_s``."""
        deadline = time.monotonic_ns() + int(timeout_s * 1e9)
        while True:
            sample = self._peek()
            if sample.receive_ns > deadline:
                time.sleep(max(0.0, (deadline - time.monotonic_ns()) * 1e-9))
                return None
            self._advance()
            if sample.values is None:
                continue  # dropped: it never arrives
            wait_ns = sample.receive_ns - time.monotonic_ns()
            if wait_ns > 0:
                time.sleep(wait_ns * 1e-9)
            return RawSample(sample.index, sample.device_ns, time.monotonic_ns(), sample.values)

    def close(self) -> None:
        pass

    # -- the schedule --------------------------------------------------------------------------
    def schedule(self, n: int, t0_ns: int = 0) -> list[RawSample]:
        """The first ``n`` samples from a start at ``t0_ns`` (``values`` None: dropped), without waiting."""
        self._t0_ns, self._i, self._last_arrival = t0_ns, 0, t0_ns
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        out = []
        for _ in range(n):
            out.append(self._peek())
            self._advance()
        return out

    def _peek(self) -> RawSample:
        if getattr(self, "_pending", None) is None or self._pending[0] != self._i:
            self._pending = (self._i, self._draw(self._i))
        return self._pending[1]

    def _advance(self) -> None:
        self._last_arrival = self._pending[1].receive_ns
        self._i += 1

    def _draw(self, i: int) -> RawSample:
        """Sample ``i``: capture time on the rate's grid, arrival after latency + jitter (in order)."""
        p, rng = self.p, self._rng
        device_ns = self._t0_ns + int(round(i * 1e9 / p["rate_hz"]))
        extra_ms = abs(rng.standard_normal()) * p["jitter_ms"]
        arrival = max(device_ns + int((p["latency_ms"] + extra_ms) * 1e6), self._last_arrival)
        faults = rng.random(4)
        if faults[0] < p["dropout"]:
            return RawSample(i, device_ns, arrival, None)
        values = self._mocap_values((device_ns - self._t0_ns) * 1e-9)
        if faults[1] < p["nan"]:
            values[int(faults[1] * 1e9) % 7] = math.nan
        if faults[2] < p["swap"]:
            values[0] += self.swap_mm * self.scale
        if faults[3] < p["backwards"]:
            device_ns -= _BACKWARDS_NS
        if self.channels != 7:
            values = np.resize(values, self.channels)
        return RawSample(i, device_ns, arrival, values)

    def _mocap_values(self, t_s: float) -> np.ndarray:
        """The pose at ``t_s`` in the stream's frame and units: (x, y, z, qw, qx, qy, qz)."""
        pos_mm, q = self.path.pose(t_s)
        out = np.empty(7)
        out[:3] = self._mocap_R @ (pos_mm - self._mocap_offset) * self.scale
        out[3:] = quat_multiply(self._mocap_q, q)
        return out


class _Circle:
    def __init__(self, radius_mm, period_s, center_mm, height_mm, phase_rad=0.0):
        self.r, self.period, self.c, self.z = radius_mm, max(period_s, 1e-3), center_mm, height_mm
        self.phase = phase_rad

    def pose(self, t_s: float):
        a = 2 * math.pi * t_s / self.period + self.phase
        pos = np.array([self.c[0] + self.r * math.cos(a), self.c[1] + self.r * math.sin(a), self.z])
        h = a + math.pi / 2  # walking along the tangent, counter-clockwise
        return pos, np.array([math.cos(h / 2), 0.0, 0.0, math.sin(h / 2)])


class _Still:
    def __init__(self, x_mm, y_mm, heading_rad, height_mm):
        self.pos = np.array([x_mm, y_mm, height_mm])
        self.q = np.array([math.cos(heading_rad / 2), 0.0, 0.0, math.sin(heading_rad / 2)])

    def pose(self, t_s: float):
        return self.pos.copy(), self.q.copy()


class _Recording:
    """A segment of a mocap container, looped, its ground-plane mean moved to ``center_mm``."""

    def __init__(self, path: Path, segment: str, center_mm):
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["format"]) != "vpigeon-mocap":
                    raise TrackingError(f"{path}: not a vpigeon mocap container")
                segments = [str(s) for s in z["segments"]]
                pos, rot, self.fps = z["world_pos_mm"], z["world_rot"], float(z["fps"])
        except (OSError, KeyError, ValueError) as exc:
            raise TrackingError(f"{path}: cannot replay it as a live bird ({exc})",
                                hint="give a .npz container with world_pos_mm/world_rot (`vpigeon synth`, "
                                     "or `vpigeon convert FILE.bvh --out trial.npz`)") from None
        if segment not in segments:
            raise TrackingError(f"{path}: no segment {segment!r} (it has {', '.join(segments)})")
        s = segments.index(segment)
        good = np.all(np.isfinite(pos[:, s]), axis=1) & np.all(np.isfinite(rot[:, s]), axis=(1, 2))
        if good.sum() < 2:
            raise TrackingError(f"{path}: segment {segment!r} has fewer than 2 complete frames")
        self.pos = pos[good, s].astype(np.float64)
        self.pos[:, :2] += np.asarray(center_mm) - self.pos[:, :2].mean(axis=0)
        self.q = np.array([quat_from_rotmat(R) for R in rot[good, s]])

    def pose(self, t_s: float):
        i = int(round(t_s * self.fps)) % len(self.pos)
        return self.pos[i].copy(), self.q[i].copy()
