"""Replay: regenerate a session's frames from its log and check them bit for bit.

The log holds everything the content of a frame depends on: the bundle (its
sha256 hashes are checked), the resolved config (arena, rates), and the mode
changes with the slot they applied at (events of kind ``mode``, with seed
and trial; closed loop: the behaviour). Replay runs the same
:class:`controller.modes.ContentEngine` without clock, renderer or device,
slot by slot, dropped slots included, and compares the 24-dof pose and the
world pose of every logged frame as raw float32 bytes. A closed-loop slot is
computed from its logged tracking record (state and live-bird pose,
:class:`controller.tracking.live.LoggedTrack`), and the behaviour's output
(turn, speed, freeze) must equal the logged one too.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from controller import config as rig_config
from controller.session_factory import SessionFactory, bundle_hashes
from controller.records import TCOL_STATE, TrackState
from controller.session_read import read_events, read_frames, read_meta, read_tracking
from controller.tracking.live import LoggedTrack
from vpigeon.errors import SessionError


@dataclasses.dataclass
class ReplayResult:
    frames: int
    mismatches: int
    first_mismatch: int | None
    max_abs_diff: float

    @property
    def ok(self) -> bool:
        return self.frames > 0 and self.mismatches == 0


def _config_from_meta(meta: dict, bundle: Path | None) -> rig_config.RigConfig:
    table = dict(meta["config"])
    table.pop("source", None)
    behaviours = table.pop("behaviour", None)
    table["calibration"] = {k: v for k, v in table["calibration"].items() if k != "extra"}
    table["calibration"].update(meta["config"]["calibration"].get("extra", {}))
    for section, values in table.items():
        table[section] = {k: ("" if v is None else v) for k, v in values.items()}
    if behaviours is not None:
        table["behaviour"] = behaviours
    if bundle is not None:
        table["model"]["bundle"] = str(bundle)
    return rig_config.from_dict(table, source=f"session config of {meta.get('started_utc', '?')}")


def _check_bundle(meta: dict, bundle_dir: Path) -> None:
    logged = meta.get("bundle_hashes", {})
    now = bundle_hashes(bundle_dir)
    if logged != now:
        changed = sorted(set(logged) ^ set(now) | {k for k in logged if now.get(k) != logged[k]})
        raise SessionError(f"bundle {bundle_dir} differs from the one the session used "
                           f"(files: {', '.join(changed)})",
                           hint="pass --bundle with the exact bundle of the session")


def replay(session: str | Path, bundle: str | Path | None = None, model=None) -> ReplayResult:
    """Regenerate every logged frame of ``session`` and compare bit for bit."""
    meta = read_meta(session)
    if meta.get("format") != "vpigeon-session":
        raise SessionError(f"{session}: not a vpigeon session (meta.format={meta.get('format')!r})")
    cfg = _config_from_meta(meta, Path(bundle) if bundle else None)
    if model is None:
        _check_bundle(meta, cfg.model.bundle)
        from controller.runtime_model import RuntimeModel
        model = RuntimeModel.load(cfg.model.bundle, threads=cfg.model.threads)
    frames = read_frames(session)
    ids = frames["frame_id"]
    if len(ids) == 0:
        raise SessionError(f"{session}: the session has no frames to replay")
    if not np.array_equal(ids, np.arange(len(ids))):
        raise SessionError(f"{session}: frame ids are not 0..{len(ids) - 1} without gaps")
    track = read_tracking(session)
    from controller.parts import head_camera_factory
    geometry = ((meta.get("calibration") or {}).get("record") or {}).get("geometry")
    factory = SessionFactory(cfg, model, None, with_log=False,
                             track=LoggedTrack(track["frame_id"], track["track_int"], track["track_float"]),
                             camera=head_camera_factory(cfg, geometry) if geometry else None)
    engine = factory.engine()
    logged_track = {int(k): i for i, k in enumerate(track["frame_id"])}
    changes: dict[int, list[dict]] = {}
    for ev in read_events(session):
        if ev["kind"] == "mode":
            changes.setdefault(ev["frame_id"], []).append(ev["detail"])
    mismatches, first, worst = 0, None, 0.0
    for k in range(len(ids)):
        for detail in changes.get(k, ()):
            engine.set_mode(*factory.resolve_mode(dict(detail)), detail.get("behaviour"))
        engine.advance_to_slot(k)
        same = (frames["pose"][k].tobytes() == engine.frame.tobytes()
                and frames["world_pos_mm"][k].tobytes() == engine.out_pos_mm.tobytes()
                and frames["world_rot"][k].tobytes() == engine.out_rot.tobytes()
                and _same_steering(engine, track, logged_track.get(k)))
        if not same:
            mismatches += 1
            first = k if first is None else first
            worst = max(worst, float(np.max(np.abs(frames["pose"][k] - engine.frame))),
                        float(np.max(np.abs(frames["world_pos_mm"][k] - engine.out_pos_mm))))
    return ReplayResult(len(ids), mismatches, first, worst)


def _same_steering(engine, track: dict, row: int | None) -> bool:
    """The regenerated tracking record of a slot equals the logged one (trivially, outside closed loop)."""
    if row is None:
        return int(engine.track_int[TCOL_STATE]) == TrackState.NONE
    return (engine.track_int.tobytes() == track["track_int"][row].tobytes()
            and engine.track_float.tobytes() == track["track_float"][row].tobytes())
