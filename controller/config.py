"""The rig configuration: one TOML file per rig, loaded once into frozen dataclasses.

:func:`load` reads the file, :func:`from_dict` validates a parsed table.
Every problem raises :class:`vpigeon.errors.ConfigError` naming the dotted key
(``display.refresh_hz``), the file and what the value must be. Every value is
checked (:data:`RULES`, rules from :mod:`vpigeon.values`): numbers finite and in
range, integers not floats, ``true``/``false`` not strings. Unknown keys are errors (typos must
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

from controller import config_tracking
from controller.config_tracking import DEFAULT_BEHAVIOURS, BehaviourConfig, TrackingConfig  # noqa: F401
from controller.records import MODE_LABELS
from vpigeon.errors import ConfigError
from vpigeon.values import Check, Flag, Invalid, Num, OneOf, Seq, Text, shown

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
    require_device: bool = False  # true: refuse to start without it (else run, log no_device, connect later)
    max_pulse_delay_ms: float = 4.0  # a pulse the device cannot start within this of its send is refused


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
    render_ahead: int = -1  # frames rendered ahead (K); 0 = the serial loop; -1 = auto (see _resolve_loop)
    content_ahead: int = 16  # slots of content kept computed ahead of the schedule (> render_ahead)
    content_ring: int = 512  # content ring size (slots): how far the content may run ahead of a stalled loop
    content: str = "process"  # "process" (own process and GIL) or "inline" (the loop thread)
    pulse_yield_us: int = 300  # the loop sleeps this long after each pulse: the kernel's I/O work gets its CPU


@dataclasses.dataclass(frozen=True)
class RealtimeConfig:
    fifo_priority: int = 0  # SCHED_FIFO priority of the loop thread; the other roles get less
    cpu: int = -1
    mlockall: bool = False
    gc_freeze: bool = True
    switch_interval_us: int = 500  # sys.setswitchinterval: how long another thread may hold the GIL
    kernel_workers_priority: int = 0  # SCHED_FIFO of the kernel's kworker threads while running (0: off)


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
        keys = config_tracking.BEHAVIOUR_KEYS
        out["behaviour"] = [{k: v for k, v in b.items() if k in ("name", "kind", *keys[b["kind"]])}
                            for b in out.pop("behaviours")]
        return out


_SECTIONS = {f.name: f.type for f in dataclasses.fields(RigConfig) if f.name not in ("source", "behaviours")}
_MM = Num(-1e5, 1e5)  # +-100 m: any arena coordinate
#: key -> its rule (vpigeon.values); a key not listed gets the rule of its default's type
#: (finite number, integer, true/false, string, list of finite numbers). A new key is one line.
RULES = {
    "display.refresh_hz": Num(1, 1000),
    "display.width_px": Num(16, 16384, integer=True),
    "display.height_px": Num(16, 16384, integer=True),
    "display.target": OneOf(("headless", "window")),
    "display.monitor": Text(256),
    "display.mode_mismatch": OneOf(("refuse", "warn")),
    "render.background": Seq(Num(0, 1), 3),
    "render.photodiode_size_px": Num(0, 1000, integer=True),
    "render.photodiode_corner": OneOf(("top-left", "top-right", "bottom-left", "bottom-right")),
    "render.samples": Check(Num(0, 16, integer=True), lambda v: v in (0, 2, 4, 8, 16), "one of 0, 2, 4, 8, 16"),
    "model.threads": Num(1, 64, integer=True),
    "model.fps": Check(Num(0, 1000), lambda v: v == 0 or v >= 1, "0 (the bundle's fps) or a number in [1, 1000]"),
    "sync.url": Check(Text(1024, non_empty=True), lambda v: "://" in v or v.startswith("/"),
                      "a device URL such as serial:///dev/ttyACM0, usb://VID:PID or sim://"),
    "sync.display_latency_ms": Num(0, 1000),
    "sync.connect_timeout_s": Num(0.1, 600),
    "sync.max_pulse_delay_ms": Num(0.1, 1000),
    "session.flush_interval_s": Num(0.01, 0.5),
    "session.mode": OneOf(MODES),
    "session.seed": Num(0, 2**63, integer=True, hi_open=True),
    "session.subject": Check(Text(200), lambda v: "\n" not in v and "\r" not in v, "one line of text"),
    "session.condition": Check(Text(200), lambda v: "\n" not in v and "\r" not in v, "one line of text"),
    "session.notes": Text(10_000),
    "report.max_drop_fraction": Num(0, 1),
    "report.max_late_fraction": Num(0, 1),
    "report.max_p99_lateness_ms": Num(0, 10_000),
    "report.max_missing_ack_fraction": Num(0, 1),
    "report.max_missing_photodiode_fraction": Num(0, 1),
    "arena.shape": OneOf(("circle", "rectangle")),
    "arena.center_mm": Seq(_MM, 2),
    "arena.radius_mm": Num(0, 1e5, lo_open=True),
    "arena.size_mm": Seq(Num(0, 2e5, lo_open=True), 2),
    "arena.margin_mm": Num(0, 1e5),
    "arena.max_turn_deg_per_s": Num(0, 36_000),
    "loop.drop_threshold": Num(0, 1, lo_open=True),
    "loop.spin_us": Num(0, 10_000, integer=True),
    "loop.ring_records": Num(64, 1_000_000, integer=True),
    "loop.render_ahead": Num(-1, 8, integer=True),
    "loop.content_ahead": Num(2, 1024, integer=True),
    "loop.content_ring": Num(16, 65536, integer=True),
    "loop.content": OneOf(("process", "inline")),
    "loop.pulse_yield_us": Num(0, 2000, integer=True),
    "realtime.switch_interval_us": Num(50, 100_000, integer=True),
    "realtime.fifo_priority": Num(0, 99, integer=True),
    "realtime.kernel_workers_priority": Num(0, 99, integer=True),
    "realtime.cpu": Num(-1, 4095, integer=True),
    **config_tracking.RULES,
}
_PATH = Text(4096)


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
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start} is {exc.object[exc.start]:#04x})",
                          hint="save the rig config as UTF-8 (see docs/example-rig.toml)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config file ({exc.strerror or exc})",
                          hint="pass --config with a readable TOML file") from None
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
    sections["loop"] = _resolve_loop(sections["loop"], sections["display"])
    _check_loop(sections["loop"], source)
    behaviours = config_tracking.behaviours_from(table.get("behaviour"), source, _section)
    config_tracking.check_tracking(sections["tracking"], behaviours, source)
    return RigConfig(**sections, behaviours=behaviours, source=source)


#: ``loop.render_ahead = -1`` (auto) by display target: offscreen, present only draws the patch, so
#: frames can be two slots ahead; a window's swap waits for every GL command queued before it
#: (frames rendered ahead included: measured under Xvfb/llvmpipe), so it renders one ahead
AUTO_RENDER_AHEAD = {"headless": 2, "window": 1}


def _resolve_loop(loop: "LoopConfig", display: "DisplayConfig") -> "LoopConfig":
    if loop.render_ahead >= 0:
        return loop
    return dataclasses.replace(loop, render_ahead=AUTO_RENDER_AHEAD[display.target])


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
    is_path = "Path" in str(field.type)
    rule = _PATH if is_path else RULES.get(re.sub(r"\[\d+\]", "", key)) or _type_rule(default)  # behaviour[2].x
    try:
        out = rule(value)
    except Invalid as exc:
        raise ConfigError(f"{source}: key {key} must be {exc}, got {shown(value)}") from None
    if not is_path:
        return out
    if out == "":
        return default  # "" = the default (None, or e.g. the bundled model)
    path = Path(out).expanduser()
    return path if path.is_absolute() else (base_dir / path).resolve()


def _type_rule(default: Any):
    """The rule of a key without an entry in :data:`RULES`, from its default's type."""
    if isinstance(default, bool):
        return Flag()
    if isinstance(default, int):
        return Num(integer=True)
    if isinstance(default, float):
        return Num()
    if isinstance(default, tuple):
        return Seq(Num(), len(default))
    return Text()


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj
