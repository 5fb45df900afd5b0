"""The soak's fault script: a seeded plan of device faults at random intervals, and its execution.

:func:`plan` draws the faults (kind, start, duration) from ``random.Random(seed)``;
:func:`inject` runs one against a :class:`benchmarks.soak_device.PluggableDevice`
and returns what was done when (host monotonic ns, the clock of the daemon's
link events, so detection time is an exact difference).
"""

from __future__ import annotations

import dataclasses
import random
import time

#: the faults the storm knows, in the order ``--order cycle`` takes them
FAULT_KINDS = ("unplug", "corrupt", "hang", "reboot")
#: duration ranges (s) drawn per kind: unplugged for, hung for, corrupting for (a reboot is instant)
DURATION_S = {"unplug": (0.2, 3.0), "corrupt": (0.1, 1.0), "hang": (0.1, 3.0), "reboot": (0.0, 0.0)}
#: per-byte bit-flip probability range of a corruption burst
FLIP_PROBABILITY = (0.005, 0.05)
#: ``durations="fixed"``: one duration per kind (s) and one flip probability (the smoke test)
FIXED_DURATION_S = {"unplug": 1.0, "corrupt": 0.5, "hang": 1.0, "reboot": 0.0}
FIXED_PROBABILITY = 0.02


@dataclasses.dataclass(frozen=True)
class Fault:
    """One planned fault: ``kind`` at ``at_s`` after the storm starts, lasting ``duration_s``."""

    kind: str
    at_s: float
    duration_s: float
    probability: float = 0.0  # corrupt: per-byte flip probability


def plan(seconds: float, seed: int, kinds=FAULT_KINDS, order: str = "random",
         gap_s: tuple[float, float] = (2.0, 8.0), warmup_s: float = 3.0, tail_s: float = 3.0,
         durations: str = "random") -> list[Fault]:
    """Faults for a storm of ``seconds``: after ``warmup_s``, one every ``gap_s`` (uniform, after the
    previous one ended), none ending later than ``tail_s`` before the end.

    ``order``: ``"random"`` draws each kind, ``"cycle"`` takes ``kinds`` in turn.
    ``durations``: ``"random"`` draws them from :data:`DURATION_S` / :data:`FLIP_PROBABILITY`,
    ``"fixed"`` takes :data:`FIXED_DURATION_S` / :data:`FIXED_PROBABILITY`.
    """
    rng = random.Random(seed)
    out, t = [], warmup_s
    while kinds:
        kind = rng.choice(kinds) if order == "random" else kinds[len(out) % len(kinds)]
        if durations == "fixed":
            duration, probability = FIXED_DURATION_S[kind], FIXED_PROBABILITY
        else:
            duration, probability = rng.uniform(*DURATION_S[kind]), rng.uniform(*FLIP_PROBABILITY)
        probability = probability if kind == "corrupt" else 0.0
        if t + duration > seconds - tail_s:
            return out
        out.append(Fault(kind, round(t, 3), round(duration, 3), round(probability, 4)))
        t += duration + rng.uniform(*gap_s)
    return out


def _sleep_until(t_ns: int) -> None:
    while True:
        dt = t_ns - time.monotonic_ns()
        if dt <= 0:
            return
        time.sleep(min(dt / 1e9, 0.5))


def inject(device, fault: Fault, start_ns: int) -> dict:
    """Wait for ``fault``'s time (``start_ns`` + ``at_s``), do it, wait its duration, undo it.

    Returns the record: ``kind``, ``start_ns`` (the instant of the fault: the cable
    pulled, SIGSTOP, SIGUSR1, the first corrupted byte possible), ``end_ns`` (replug,
    SIGCONT, end of the burst), ``duration_s``, ``probability``, ``instance`` (which
    plug-in of the device took it).
    """
    _sleep_until(start_ns + int(fault.at_s * 1e9))
    instance = device.current.index if device.current is not None else -1
    if fault.kind == "unplug":
        t0 = device.unplug()
        time.sleep(fault.duration_s)
        device.plug()
        t1 = device.current.plugged_ns
    elif fault.kind == "hang":
        t0 = device.hang_start()
        time.sleep(fault.duration_s)
        t1 = device.hang_end()
    elif fault.kind == "reboot":
        t0 = t1 = device.reboot()
    elif fault.kind == "corrupt":
        t0 = device.corrupt(fault.duration_s, fault.probability)
        time.sleep(fault.duration_s)
        t1 = time.monotonic_ns()
    else:
        raise ValueError(f"unknown fault kind {fault.kind!r}")
    return {"kind": fault.kind, "start_ns": t0, "end_ns": t1, "duration_s": fault.duration_s,
            "probability": fault.probability, "instance": instance, "planned_at_s": fault.at_s}
