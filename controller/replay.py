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
import tempfile
from pathlib import Path

import numpy as np

from controller import config as rig_config
from controller.provenance import bundle_hashes, file_sha256
from controller.records import TCOL_STATE, TrackState
from controller.session_factory import SessionFactory
from controller.session_log import connect
from controller.session_read import read_events, read_frames, read_meta, read_tracking
from controller.session_trials import read_trials, trial_at, trial_bytes
from controller.tracking.live import LoggedTrack
from vpigeon.errors import SessionError


@dataclasses.dataclass
class ReplayResult:
    frames: int
    mismatches: int
    first_mismatch: int | None
    max_abs_diff: float
    notes: list = dataclasses.field(default_factory=list)  # e.g. a trial that changed since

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
    with tempfile.TemporaryDirectory(prefix="vpigeon-replay-") as tmp:
        trials = _TrialSource(session, cfg, Path(tmp))
        changes: dict[int, list[dict]] = {}
        for ev in read_events(session):
            if ev["kind"] == "mode":
                changes.setdefault(ev["frame_id"], []).append(trials.resolve(ev["frame_id"], ev["detail"]))
        result = _compare(frames, factory, engine, changes, track)
    result.notes = trials.notes
    return result


class _TrialSource:
    """Playback trials for replay: the copy stored in the session, checked against the original.

    A mode event's trial path is swapped for a file holding the session's
    stored bytes (``controller.session_trials``); when the original still
    exists and its sha256 differs, a note says so (the stored copy is what
    the session played). Sessions without stored trials use the path as is.
    """

    def __init__(self, session, cfg, tmp: Path):
        self.session, self.tmp, self.notes = Path(session), tmp, []
        self.default = str(cfg.session.trial) if cfg.session.trial else None
        db = connect(session, read_only=True)
        try:
            self.rows = read_trials(db)
            self._bytes = {r["sha256"]: trial_bytes(db, r["sha256"], session) for r in self.rows}
        finally:
            db.close()

    def resolve(self, frame_id: int, detail: dict) -> dict:
        if detail.get("mode") != "playback":
            return detail
        path = detail.get("trial") or self.default
        row = trial_at(self.rows, path, frame_id) if path else None
        if row is None:
            if path and not Path(path).is_file():
                raise SessionError(f"{self.session}: trial {path} (frame {frame_id}) is gone and the "
                                   "session holds no copy of it (it predates stored trials)",
                                   hint="put the trial file back at that path")
            return detail
        self._check_original(path, row)
        copy = self.tmp / f"{row['sha256']}.npz"
        if not copy.exists():
            copy.write_bytes(self._bytes[row["sha256"]])
        return {**detail, "trial": str(copy)}

    def _check_original(self, path: str, row: dict) -> None:
        where = Path(path)
        if not where.is_file():
            self.notes.append(f"trial {path} has moved or is gone; replaying the copy stored in the session")
            return
        now = file_sha256(where)
        if now != row["sha256"]:
            self.notes.append(f"trial {path} changed since the session: sha256 {now} != {row['sha256']} "
                              "(the session's); replaying the copy stored in the session")


def _compare(frames: dict, factory, engine, changes: dict, track: dict) -> ReplayResult:
    ids = frames["frame_id"]
    logged_track = {int(k): i for i, k in enumerate(track["frame_id"])}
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
