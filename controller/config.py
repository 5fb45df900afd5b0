"""The rig configuration: one TOML file per rig, loaded once into frozen dataclasses.

:func:`load` reads the file, :func:`from_dict` validates a parsed table.
Every problem raises :class:`vpigeon.errors.ConfigError` naming the dotted key
(``display.refresh_hz``) and the file. Unknown keys are errors (typos must
not pass silently), except inside ``[calibration]``, which is left open for
the calibration part: its keys other than ``file`` and ``allow_mismatch``
are kept verbatim in ``CalibrationConfig.extra``.

Relative paths are resolved against the directory of the config file. The
documented example is ``docs/example-rig.toml``.
"""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path
from typing import Any

from controller.records import MODE_LABELS
from vpigeon.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DEFAULT_BUNDLE = Path(__file__).parent / "default_bundle"
MODES = MODE_LABELS  # the one list of modes (controller.records.Mode)


@dataclasses.dataclass(frozen=True)
class DisplayConfig:
    refresh_hz: float = 120.0
    width_px: int = 1280
    height_px: int = 720
    target: str = "headless"  # "headless" | "window"
    monitor: str = ""  # window target: monitor name or index ("" = primary)


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    background: tuple[float, float, float] = (0.55, 0.6, 0.55)
    photodiode_size_px: int = 40
    photodiode_corner: str = "bottom-right"
    samples: int = 0  # MSAA samples (0 = off; set 4 on a GPU rig)


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    bundle: Path = DEFAULT_BUNDLE
    threads: int = 1
    fps: float = 0.0  # 0 = take the bundle's fps


@dataclasses.dataclass(frozen=True)
class SyncConfig:
    url: str = "sim://"
    display_latency_ms: float = 0.0  # expected photodiode delay, used to join edges to frames
    connect_timeout_s: float = 5.0  # how long start-up waits for the device to answer


@dataclasses.dataclass(frozen=True)
class SessionConfig:
    log_dir: Path = Path("sessions")
    flush_interval_s: float = 0.25
    autostart: bool = True
    mode: str = "generate"
    seed: int = 0
    trial: Path | None = None


@dataclasses.dataclass(frozen=True)
class ArenaConfig:
    shape: str = "circle"  # "circle" | "rectangle"
    center_mm: tuple[float, float] = (0.0, 0.0)
    radius_mm: float = 600.0  # circle
    size_mm: tuple[float, float] = (1200.0, 800.0)  # rectangle (x, y)
    margin_mm: float = 150.0
    max_turn_deg_per_s: float = 120.0


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    drop_threshold: float = 0.5  # fraction of a period
    spin_us: int = 300
    ring_records: int = 8192
    render_ahead: int = 2  # frames rendered ahead (K); 0 = the serial loop (baseline)
    content_ahead: int = 16  # slots of content kept computed ahead of the schedule (> render_ahead)
    content_ring: int = 512  # content ring size (slots): how far the content may run ahead of a stalled loop
    content: str = "process"  # "process" (own process and GIL) or "inline" (the loop thread)


@dataclasses.dataclass(frozen=True)
class RealtimeConfig:
    fifo_priority: int = 0  # SCHED_FIFO priority of the loop thread; the other roles get less
    cpu: int = -1
    mlockall: bool = False
    gc_freeze: bool = True
    switch_interval_us: int = 500  # sys.setswitchinterval: how long another thread may hold the GIL


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    socket: Path = Path("vpigeon.sock")


@dataclasses.dataclass(frozen=True)
class CalibrationConfig:
    file: Path | None = None
    allow_mismatch: bool = False
    extra: dict = dataclasses.field(default_factory=dict)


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


@dataclasses.dataclass(frozen=True)
class RigConfig:
    display: DisplayConfig = DisplayConfig()
    render: RenderConfig = RenderConfig()
    model: ModelConfig = ModelConfig()
    sync: SyncConfig = SyncConfig()
    session: SessionConfig = SessionConfig()
    arena: ArenaConfig = ArenaConfig()
    loop: LoopConfig = LoopConfig()
    realtime: RealtimeConfig = RealtimeConfig()
    control: ControlConfig = ControlConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    tracking: TrackingConfig = TrackingConfig()
    behaviours: tuple = DEFAULT_BEHAVIOURS  # BehaviourConfig, from the [[behaviour]] tables
    source: str = "<defaults>"

    def behaviour_index(self, name: str | None) -> int:
        """Index of the behaviour called ``name`` (None or "": ``tracking.behaviour``, else the first)."""
        name = name or self.tracking.behaviour or self.behaviours[0].name
        for i, b in enumerate(self.behaviours):
            if b.name == name:
                return i
        raise ConfigError(f"{self.source}: no behaviour {name!r} (known: "
                          f"{', '.join(b.name for b in self.behaviours)})",
                          hint="name one of the [[behaviour]] tables of the rig config")

    def as_dict(self) -> dict:
        """JSON-ready resolved config (for the session metadata); behaviours under ``behaviour``."""
        out = _jsonable(dataclasses.asdict(self))
        out["behaviour"] = [{k: v for k, v in b.items() if k in ("name", "kind", *BEHAVIOUR_KEYS[b["kind"]])}
                            for b in out.pop("behaviours")]
        return out


_SECTIONS = {f.name: f.type for f in dataclasses.fields(RigConfig) if f.name not in ("source", "behaviours")}
_CHECKS = {
    "display.refresh_hz": lambda v: 1 <= v <= 1000,
    "display.width_px": lambda v: 16 <= v <= 16384,
    "display.height_px": lambda v: 16 <= v <= 16384,
    "display.target": lambda v: v in ("headless", "window"),
    "render.background": lambda v: all(0 <= c <= 1 for c in v),
    "render.photodiode_size_px": lambda v: 0 <= v <= 1000,
    "render.photodiode_corner": lambda v: v in ("top-left", "top-right", "bottom-left", "bottom-right"),
    "render.samples": lambda v: v in (0, 2, 4, 8, 16),
    "model.threads": lambda v: 1 <= v <= 64,
    "model.fps": lambda v: v == 0 or 1 <= v <= 1000,
    "sync.url": lambda v: "://" in v or v.startswith("/"),
    "sync.display_latency_ms": lambda v: 0 <= v <= 1000,
    "sync.connect_timeout_s": lambda v: 0.1 <= v <= 600,
    "session.flush_interval_s": lambda v: 0.01 <= v <= 0.5,
    "session.mode": lambda v: v in MODES,
    "session.seed": lambda v: 0 <= v < 2**63,
    "arena.shape": lambda v: v in ("circle", "rectangle"),
    "arena.radius_mm": lambda v: v > 0,
    "arena.size_mm": lambda v: all(c > 0 for c in v),
    "arena.margin_mm": lambda v: v >= 0,
    "arena.max_turn_deg_per_s": lambda v: v >= 0,
    "loop.drop_threshold": lambda v: 0 < v <= 1,
    "loop.spin_us": lambda v: 0 <= v <= 10_000,
    "loop.ring_records": lambda v: 64 <= v <= 1_000_000,
    "loop.render_ahead": lambda v: 0 <= v <= 8,
    "loop.content_ahead": lambda v: 2 <= v <= 1024,
    "loop.content_ring": lambda v: 16 <= v <= 65536,
    "loop.content": lambda v: v in ("process", "inline"),
    "realtime.switch_interval_us": lambda v: 50 <= v <= 100_000,
    "realtime.fifo_priority": lambda v: 0 <= v <= 99,
    "realtime.cpu": lambda v: v >= -1,
    "tracking.url": lambda v: v == "" or "://" in v,
    "tracking.units": lambda v: v in ("mm", "m"),
    "tracking.quaternion": lambda v: v in ("wxyz", "xyzw"),
    "tracking.min_rate_hz": lambda v: 1 <= v <= 10_000,
    "tracking.max_rate_hz": lambda v: 1 <= v <= 10_000,
    "tracking.connect_timeout_s": lambda v: 0.1 <= v <= 600,
    "tracking.lost_after_ms": lambda v: 1 <= v <= 60_000,
    "tracking.max_speed_mm_s": lambda v: 0 < v <= 100_000,
    "tracking.jump_floor_mm": lambda v: 0 <= v <= 10_000,
    "tracking.content_lead_us": lambda v: 500 <= v <= 1_000_000,
    "tracking.render_ahead": lambda v: 1 <= v <= 8,
    "tracking.prefetch_frames": lambda v: 1 <= v <= 1024,
    "tracking.eye_offset_mm": lambda v: all(abs(c) <= 1000 for c in v),
    "behaviour.name": lambda v: v.isidentifier(),
    "behaviour.kind": lambda v: v in BEHAVIOUR_KEYS,
    "behaviour.turn_gain_per_s": lambda v: 0 <= v <= 1000,
    "behaviour.turn_integral_per_s2": lambda v: 0 <= v <= 10_000,
    "behaviour.max_turn_deg_per_s": lambda v: 0 <= v <= 3600,
    "behaviour.speed_scale": lambda v: 0 <= v <= 5,
    "behaviour.distance_mm": lambda v: 0 <= v <= 100_000,
    "behaviour.speed_gain_per_mm": lambda v: 0 <= v <= 10,
    "behaviour.max_speed_scale": lambda v: 0 <= v <= 5,
    "behaviour.threshold_mm": lambda v: 0 < v <= 100_000,
    "behaviour.hysteresis_mm": lambda v: 0 <= v <= 100_000,
    "behaviour.react": lambda v: v in ("freeze", "retreat"),
    "behaviour.retreat_speed_scale": lambda v: 0 <= v <= 5,
}


def load(path: str | Path) -> RigConfig:
    """Read and validate a rig TOML file."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            table = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found",
                          hint="pass --config with an existing file (see docs/example-rig.toml)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return from_dict(table, base_dir=path.parent, source=str(path))


def from_dict(table: dict, base_dir: str | Path = ".", source: str = "<dict>") -> RigConfig:
    """Validate a parsed TOML table; relative paths resolve against ``base_dir``."""
    base_dir = Path(base_dir)
    for name in table:
        if name not in _SECTIONS and name != "behaviour":
            raise ConfigError(f"{source}: unknown section [{name}] (known: {', '.join(_SECTIONS)}, "
                              "[[behaviour]])")
    sections = {}
    for name, cls in _SECTIONS.items():
        raw = table.get(name, {})
        if not isinstance(raw, dict):
            raise ConfigError(f"{source}: key {name} must be a table [{name}]")
        sections[name] = _section(name, globals()[cls] if isinstance(cls, str) else cls, raw,
                                  base_dir, source)
    _check_loop(sections["loop"], source)
    behaviours = _behaviours(table.get("behaviour"), source)
    _check_tracking(sections["tracking"], behaviours, source)
    return RigConfig(**sections, behaviours=behaviours, source=source)


def _behaviours(raw, source: str) -> tuple:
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
        b = _section(where, BehaviourConfig, t, Path("."), source)
        unused = sorted(set(t) - {"name", "kind", *BEHAVIOUR_KEYS[b.kind]})
        if unused:
            raise ConfigError(f"{source}: key {where}.{unused[0]} is not used by kind {b.kind!r} "
                              f"(it uses: {', '.join(BEHAVIOUR_KEYS[b.kind])})")
        if b.name in names:
            raise ConfigError(f"{source}: {where}: a second behaviour called {b.name!r}")
        names.add(b.name)
        out.append(b)
    return tuple(out)


def _check_tracking(tracking: "TrackingConfig", behaviours: tuple, source: str) -> None:
    """Keys of [tracking] that must agree with each other and with the behaviours."""
    if tracking.min_rate_hz > tracking.max_rate_hz:
        raise ConfigError(f"{source}: tracking.min_rate_hz ({tracking.min_rate_hz:g}) is above "
                          f"tracking.max_rate_hz ({tracking.max_rate_hz:g})")
    if tracking.behaviour and tracking.behaviour not in {b.name for b in behaviours}:
        raise ConfigError(f"{source}: key tracking.behaviour names no behaviour ({tracking.behaviour!r}; "
                          f"known: {', '.join(b.name for b in behaviours)})")


def _check_loop(loop: "LoopConfig", source: str) -> None:
    """Keys of [loop] that must agree with each other."""
    if loop.render_ahead > 0 and loop.content_ahead <= loop.render_ahead:
        raise ConfigError(f"{source}: loop.content_ahead ({loop.content_ahead}) must be larger than "
                          f"loop.render_ahead ({loop.render_ahead})",
                          hint="the content must be ready before a frame can be rendered ahead")
    if loop.content_ring < loop.content_ahead:
        raise ConfigError(f"{source}: loop.content_ring ({loop.content_ring}) is smaller than "
                          f"loop.content_ahead ({loop.content_ahead})", hint="raise loop.content_ring")


def _section(name: str, cls: type, raw: dict, base_dir: Path, source: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    extra = {}
    for key, value in raw.items():
        if key not in fields or key == "extra":
            if name == "calibration":
                extra[key] = value
                continue
            raise ConfigError(f"{source}: unknown key {name}.{key} (known: {', '.join(fields)})")
        values[key] = _convert(f"{name}.{key}", fields[key], value, base_dir, source)
    if name == "calibration":
        values["extra"] = extra
    return cls(**values)


def _convert(key: str, field: dataclasses.Field, value: Any, base_dir: Path, source: str):
    default = field.default if field.default is not dataclasses.MISSING else None
    typ = str(field.type)
    try:
        if "Path" in typ:
            if value == "":
                return default  # "" = the default (None, or e.g. the bundled model)
            if not isinstance(value, str):
                raise TypeError("a path string")
            path = Path(value).expanduser()
            return path if path.is_absolute() else (base_dir / path).resolve()
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise TypeError("true or false")
            out = value
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError("an integer")
            out = value
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError("a number")
            out = float(value)
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise TypeError("a string")
            out = value
        elif isinstance(default, tuple):
            if not isinstance(value, list) or len(value) != len(default) or not all(
                    isinstance(c, (int, float)) and not isinstance(c, bool) for c in value):
                raise TypeError(f"a list of {len(default)} numbers")
            out = tuple(float(c) for c in value)
        else:  # pragma: no cover
            out = value
    except TypeError as exc:
        raise ConfigError(f"{source}: key {key} must be {exc}, got {value!r}") from None
    check = _CHECKS.get(re.sub(r"\[\d+\]", "", key))  # behaviour[2].kind -> behaviour.kind
    if check is not None and not check(out):
        raise ConfigError(f"{source}: key {key} has an invalid value {value!r}")
    return out


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj
