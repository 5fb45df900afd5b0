"""A local LSL outlet that streams a ``sim://`` live bird: a lab stream without a mocap system.

    python -m controller.tracking.lsl_serve NAME SIM_URL [--seconds S] [--nominal-rate HZ]

publishes the samples of ``SIM_URL`` (:mod:`controller.tracking.sim`) as the
LSL stream ``NAME`` (type ``MoCap``, double precision, the sim's channel
count), each stamped with its capture time (LSL's ``local_clock`` is the host
monotonic clock) and pushed when it "arrives" (after the sim's latency and
jitter). ``--nominal-rate`` declares another rate than the one it sends (to
test the rate check). Prints ``ready`` once the outlet exists. Used by the
tests and ``vpigeon bench --mode closedloop --tracker lsl``.
"""

from __future__ import annotations

import argparse
import sys
import time


def serve(name: str, url: str, seconds: float = 0.0, nominal_rate_hz: float | None = None) -> int:
    """Stream ``url`` as the LSL stream ``name`` for ``seconds`` (0: until killed); returns samples sent."""
    import pylsl

    from controller.tracking.sim import SimSource
    src = SimSource(url)
    info = src.open()
    rate = info["rate_hz"] if nominal_rate_hz is None else nominal_rate_hz
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, "MoCap", int(info["channels"]), float(rate),
                                                 pylsl.cf_double64, f"vpigeon-sim-{name}"))
    print("ready", flush=True)
    sent, end = 0, time.monotonic() + seconds if seconds > 0 else float("inf")
    while time.monotonic() < end:
        sample = src.read(0.1)
        if sample is None:
            continue
        outlet.push_sample(sample.values.tolist(), sample.device_ns * 1e-9)
        sent += 1
    return sent


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m controller.tracking.lsl_serve", description=__doc__.split("\n")[0])
    p.add_argument("name")
    p.add_argument("url")
    p.add_argument("--seconds", type=float, default=0.0)
    p.add_argument("--nominal-rate", type=float)
    a = p.parse_args(argv)
    serve(a.name, a.url, a.seconds, a.nominal_rate)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
