"""``lsl://NAME``: a Lab Streaming Layer stream through ``pylsl`` (its wheel brings liblsl).

``lsl://Pigeon1?type=MoCap&timeout_s=5``: the stream called ``Pigeon1`` (and,
if given, of type ``MoCap``), resolved on the local network within
``timeout_s`` (default: the caller's). Vicon, OptiTrack and Qualisys all
publish rigid bodies to LSL; configure one that sends 7 channels per sample
(x, y, z, and the orientation quaternion).

Time: LSL stamps each sample with the sender's ``local_clock`` at capture;
the inlet's clock synchronisation (``proc_clocksync``) maps it to this host's
``local_clock``, which on Linux is ``CLOCK_MONOTONIC``, the loop's clock
(``time.monotonic_ns``). Timestamps are *not* monotonised or de-jittered by
LSL: a clock that goes backwards must be seen (and rejected) by the tracker.
"""

from __future__ import annotations

import time

import numpy as np

from controller.tracking.source import RawSample, query
from vpigeon.errors import TrackingError


class LslSource:
    """One LSL inlet (see the module docstring).

    Parameters
    ----------
    url : str
        ``lsl://NAME?type=TYPE&timeout_s=S``.
    """

    def __init__(self, url: str):
        from urllib.parse import unquote, urlsplit
        self.url = url
        self.name = unquote(urlsplit(url).netloc)
        self.params = query(url)
        if not self.name:
            raise TrackingError(f"tracking URL {url!r} names no stream", hint="use lsl://STREAM_NAME")
        self.inlet = None
        self._index = 0

    def open(self, timeout_s: float = 5.0) -> dict:
        """Resolve the stream and open an inlet; TrackingError when it is not found in time."""
        try:
            import pylsl
        except ImportError as exc:  # pragma: no cover - pylsl is a dependency
            raise TrackingError(f"{self.url}: pylsl is not available ({exc})",
                                hint="reinstall vpigeon (`pip install -e .`)") from None
        timeout_s = float(self.params.get("timeout_s", timeout_s))
        found = [s for s in pylsl.resolve_byprop("name", self.name, 1, timeout_s)
                 if "type" not in self.params or s.type() == self.params["type"]]
        if not found:
            kind = f" of type {self.params['type']!r}" if "type" in self.params else ""
            raise TrackingError(f"{self.url}: no LSL stream named {self.name!r}{kind} found within "
                                f"{timeout_s:g} s", hint="start the mocap software's LSL output (or check "
                                "the name with an LSL viewer); the machines must share a network")
        info = found[0]
        if info.channel_format() in (pylsl.cf_string, pylsl.cf_undefined):
            raise TrackingError(f"{self.url}: the stream sends strings, not numbers",
                                hint="stream the rigid body's position and quaternion as numbers")
        self.inlet = pylsl.StreamInlet(info, max_buflen=1, processing_flags=pylsl.proc_clocksync)
        try:
            self.inlet.open_stream(timeout_s)
        except pylsl.TimeoutError:
            raise TrackingError(f"{self.url}: the stream did not open within {timeout_s:g} s") from None
        return {"name": info.name(), "type": info.type(), "channels": info.channel_count(),
                "rate_hz": info.nominal_srate(), "source_id": info.source_id(),
                "hostname": info.hostname(), "source": "lsl"}

    def read(self, timeout_s: float) -> RawSample | None:
        """The next sample (its LSL timestamp mapped to this host), or None after ``timeout_s``."""
        values, stamp = self.inlet.pull_sample(timeout=timeout_s)
        if values is None:
            return None
        receive_ns = time.monotonic_ns()
        self._index += 1
        return RawSample(self._index, int(round(stamp * 1e9)), receive_ns, np.asarray(values, np.float64))

    def close(self) -> None:
        if self.inlet is not None:
            try:
                self.inlet.close_stream()
            except Exception:  # closing must not fail the shutdown
                pass
            self.inlet = None
