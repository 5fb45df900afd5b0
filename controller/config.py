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
    monitor: str = ""  # window target: index or name from `vpigeon display list` ("" = the first)
    fullscreen: bool = True  # window target: fullscreen on the monitor (rig), or a desktop window
    mode_mismatch: str = "refuse"  # "refuse" | "warn": the monitor's mode / window is not width x height
    allow_refresh_mismatch: bool = False  # warn instead of refusing when the measured refresh differs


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
    subject: str = ""  # default session labels (`vpigeon ctl start --subject/--condition/--notes`)
    condition: str = ""
    notes: str = ""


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
class ReportConfig:
    """Thresholds of the verdict of `vpigeon session report` (usable / not usable)."""

    max_drop_fraction: float = 0.001  # dropped / all slots
    max_late_fraction: float = 0.001  # shown late (presented - scheduled > one period) / shown
    max_p99_lateness_ms: float = 8.0  # 99th percentile of presented - scheduled (ms)
    max_missing_ack_fraction: float = 0.001  # shown frames without a device ACK / shown
    max_missing_photodiode_fraction: float = 1.0  # shown frames without a photodiode edge / shown (1 = off)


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
    report: ReportConfig = ReportConfig()
    source: str = "<defaults>"

    def as_dict(self) -> dict:
        """JSON-ready resolved config (for the session metadata)."""
        return _jsonable(dataclasses.asdict(self))


_SECTIONS = {f.name: f.type for f in dataclasses.fields(RigConfig) if f.name != "source"}
_CHECKS = {
    "display.refresh_hz": lambda v: 1 <= v <= 1000,
    "display.width_px": lambda v: 16 <= v <= 16384,
    "display.height_px": lambda v: 16 <= v <= 16384,
    "display.target": lambda v: v in ("headless", "window"),
    "display.mode_mismatch": lambda v: v in ("refuse", "warn"),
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
    "session.subject": lambda v: len(v) <= 200 and "\n" not in v,
    "session.condition": lambda v: len(v) <= 200 and "\n" not in v,
    "session.notes": lambda v: len(v) <= 10_000,
    "report.max_drop_fraction": lambda v: 0 <= v <= 1,
    "report.max_late_fraction": lambda v: 0 <= v <= 1,
    "report.max_p99_lateness_ms": lambda v: 0 <= v <= 10_000,
    "report.max_missing_ack_fraction": lambda v: 0 <= v <= 1,
    "report.max_missing_photodiode_fraction": lambda v: 0 <= v <= 1,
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
        if name not in _SECTIONS:
            raise ConfigError(f"{source}: unknown section [{name}] (known: {', '.join(_SECTIONS)})")
    sections = {}
    for name, cls in _SECTIONS.items():
        raw = table.get(name, {})
        if not isinstance(raw, dict):
            raise ConfigError(f"{source}: key {name} must be a table [{name}]")
        sections[name] = _section(name, globals()[cls] if isinstance(cls, str) else cls, raw,
                                  base_dir, source)
    _check_loop(sections["loop"], source)
    return RigConfig(**sections, source=source)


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
    check = _CHECKS.get(key)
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
