"""The ``[tracking]`` section and the ``[[behaviour]]`` tables of the rig config (the closed loop).

Loaded by :mod:`controller.config` like every other section; this module holds
their dataclasses, their value rules (:data:`RULES`, merged into the config's)
and the checks that span keys. See docs/rig.md, "Closed loop".
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from vpigeon.errors import ConfigError
from vpigeon.values import Check, Num, OneOf, Seq, Text


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    url: str = ""  # "" = no tracking input; lsl://NAME, sim://circle, sim:///trial.npz (controller.tracking)
    units: str = "mm"  # units of the stream's positions: "mm" | "m"
    quaternion: str = "wxyz"  # order of the stream's orientation quaternion: "wxyz" | "xyzw"
    min_rate_hz: float = 100.0  # a stream whose nominal rate is outside [min, max] is refused
    max_rate_hz: float = 500.0
    connect_timeout_s: float = 5.0
    lost_after_ms: float = 250.0  # no new sample for this long: open-loop generate until one comes
    max_speed_mm_s: float = 3000.0  # a pose further from the last than this speed allows is a jump
    jump_floor_mm: float = 30.0  # ... plus this much noise
    behaviour: str = ""  # behaviour of `mode closedloop` without --behaviour ("" = the first)
    content_lead_us: int = 6000  # closed loop: a slot is computed this long before its deadline
    render_ahead: int = 1  # closed loop: frames rendered ahead
    prefetch_frames: int = 8  # closed loop: model frames computed ahead of the slots
    allow_uncalibrated: bool = False  # run without a tracking calibration (mocap frame = world frame)
    head_perspective: bool = False  # closed loop: the off-axis camera follows the tracked eye
    eye_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the eye in the tracked body's frame


@dataclasses.dataclass(frozen=True)
class BehaviourConfig:
    """One ``[[behaviour]]`` table: what the bird does towards the live bird (controller/behaviours.py)."""

    name: str = ""
    kind: str = ""  # orient | approach | follow | avoid
    away: bool = False  # orient: turn away from the live bird instead of towards it
    turn_gain_per_s: float = 6.0  # heading error (rad) -> added turn rate (rad/s)
    turn_integral_per_s2: float = 9.0  # integral of the heading error -> added turn rate (PI control)
    max_turn_deg_per_s: float = 240.0  # strongest added turn rate
    speed_scale: float = 1.0  # orient: the gait's ground speed while orienting (0 = turn on the spot)
    distance_mm: float = 300.0  # approach: preferred distance; follow: distance behind the live bird
    speed_gain_per_mm: float = 0.01  # approach/follow: speed scale per mm of distance error
    max_speed_scale: float = 2.0  # approach/follow: fastest gait speed (x the generated one)
    threshold_mm: float = 250.0  # avoid: react when the live bird is closer than this
    hysteresis_mm: float = 50.0  # avoid: ... until it is this much further again
    react: str = "freeze"  # avoid: "freeze" (hold the posture) | "retreat" (turn away and walk)
    retreat_speed_scale: float = 1.5  # avoid/retreat: gait speed while retreating


#: keys each behaviour kind uses besides ``name`` and ``kind`` (any other key is an error)
BEHAVIOUR_KEYS = {
    "orient": ("away", "turn_gain_per_s", "turn_integral_per_s2", "max_turn_deg_per_s", "speed_scale"),
    "approach": ("turn_gain_per_s", "turn_integral_per_s2", "max_turn_deg_per_s", "distance_mm",
                 "speed_gain_per_mm", "max_speed_scale"),
    "follow": ("turn_gain_per_s", "turn_integral_per_s2", "max_turn_deg_per_s", "distance_mm",
               "speed_gain_per_mm", "max_speed_scale"),
    "avoid": ("threshold_mm", "hysteresis_mm", "react", "turn_gain_per_s", "turn_integral_per_s2",
              "max_turn_deg_per_s", "retreat_speed_scale"),
}
#: the behaviours a rig has when its config lists no ``[[behaviour]]``
DEFAULT_BEHAVIOURS = (
    BehaviourConfig(name="orient", kind="orient"),
    BehaviourConfig(name="orient_away", kind="orient", away=True),
    BehaviourConfig(name="approach", kind="approach"),
    BehaviourConfig(name="follow", kind="follow"),
    BehaviourConfig(name="freeze", kind="avoid", react="freeze"),
    BehaviourConfig(name="retreat", kind="avoid", react="retreat"),
)


#: key -> rule of the closed-loop keys (``behaviour.KEY`` applies to every ``[[behaviour]]`` table)
RULES = {
    "tracking.url": Check(Text(1024), lambda v: v == "" or "://" in v, '"" (none) or a tracking URL'),
    "tracking.units": OneOf(("mm", "m")),
    "tracking.quaternion": OneOf(("wxyz", "xyzw")),
    "tracking.min_rate_hz": Num(1, 10_000),
    "tracking.max_rate_hz": Num(1, 10_000),
    "tracking.connect_timeout_s": Num(0.1, 600),
    "tracking.lost_after_ms": Num(1, 60_000),
    "tracking.max_speed_mm_s": Num(0, 100_000, lo_open=True),
    "tracking.jump_floor_mm": Num(0, 10_000),
    "tracking.behaviour": Text(100),
    "tracking.content_lead_us": Num(500, 1_000_000, integer=True),
    "tracking.render_ahead": Num(1, 8, integer=True),
    "tracking.prefetch_frames": Num(1, 1024, integer=True),
    "tracking.eye_offset_mm": Seq(Num(-1000, 1000), 3),
    "behaviour.name": Check(Text(100, non_empty=True), str.isidentifier, "a name (letters, digits, _)"),
    "behaviour.kind": OneOf(tuple(BEHAVIOUR_KEYS)),
    "behaviour.turn_gain_per_s": Num(0, 1000),
    "behaviour.turn_integral_per_s2": Num(0, 10_000),
    "behaviour.max_turn_deg_per_s": Num(0, 3600),
    "behaviour.speed_scale": Num(0, 5),
    "behaviour.distance_mm": Num(0, 100_000),
    "behaviour.speed_gain_per_mm": Num(0, 10),
    "behaviour.max_speed_scale": Num(0, 5),
    "behaviour.threshold_mm": Num(0, 100_000, lo_open=True),
    "behaviour.hysteresis_mm": Num(0, 100_000),
    "behaviour.react": OneOf(("freeze", "retreat")),
    "behaviour.retreat_speed_scale": Num(0, 5),
}


def behaviours_from(raw, source: str, section) -> tuple:
    """The ``[[behaviour]]`` tables (none: :data:`DEFAULT_BEHAVIOURS`); each key checked for its kind."""
    if raw is None:
        return DEFAULT_BEHAVIOURS
    if not isinstance(raw, list) or not raw or not all(isinstance(t, dict) for t in raw):
        raise ConfigError(f"{source}: behaviour must be one or more [[behaviour]] tables")
    out, names = [], set()
    for i, t in enumerate(raw):
        where = f"behaviour[{i}]"
        for key in ("name", "kind"):
            if key not in t:
                raise ConfigError(f"{source}: {where} has no {key} (kinds: {', '.join(BEHAVIOUR_KEYS)})")
        b = section(where, BehaviourConfig, t, Path("."), source)
        unused = sorted(set(t) - {"name", "kind", *BEHAVIOUR_KEYS[b.kind]})
        if unused:
            raise ConfigError(f"{source}: key {where}.{unused[0]} is not used by kind {b.kind!r} "
                              f"(it uses: {', '.join(BEHAVIOUR_KEYS[b.kind])})")
        if b.name in names:
            raise ConfigError(f"{source}: {where}: a second behaviour called {b.name!r}")
        names.add(b.name)
        out.append(b)
    return tuple(out)


def check_tracking(tracking: "TrackingConfig", behaviours: tuple, source: str) -> None:
    """Keys of [tracking] that must agree with each other and with the behaviours."""
    if tracking.min_rate_hz > tracking.max_rate_hz:
        raise ConfigError(f"{source}: tracking.min_rate_hz ({tracking.min_rate_hz:g}) is above "
                          f"tracking.max_rate_hz ({tracking.max_rate_hz:g})")
    if tracking.behaviour and tracking.behaviour not in {b.name for b in behaviours}:
        raise ConfigError(f"{source}: key tracking.behaviour names no behaviour ({tracking.behaviour!r}; "
                          f"known: {', '.join(b.name for b in behaviours)})")
