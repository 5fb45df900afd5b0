"""``vpigeon session export SESSION --nwb OUT.nwb``: a session as an NWB 2 file (``pynwb``).

Needs the optional extra: ``pip install 'vpigeon[nwb]'``. The file holds, so
that a lab can align the stimulus with its mocap and neural recordings:

- acquisition ``presented_frames``: the frame id of every shown frame at its
  present time;
- acquisition ``sync_pulses``: the frame id of every pulse at the host time
  it was sent, and ``sync_pulse_edges``: the device's edge time (µs, device
  clock) at its host-mapped time (where the clock sync mapped it);
- acquisition ``photodiode_edges``: 1 (rising, patch on) / 0 (falling) at the
  host-mapped edge time;
- processing module ``behavior``: ``Position`` with one ``SpatialSeries``
  per segment (body, head, left_foot, right_foot; metres, the rig's world
  frame), ``segment_rotation`` (T, 4, 3, 3) and ``pose_24dof`` (T, 24), all
  at the shown frames' present times;
- epochs: one per run of one mode (tag = the mode);
- subject (``subject_id``), session description, notes, and the session's
  provenance (config text, hashes, software) in ``notes``/``data_collection``.

Times are seconds since the session's slot 0 (``t0_ns``, host
``CLOCK_MONOTONIC``); ``session_start_time`` is the wall-clock time the
session was opened (a few periods before slot 0).
"""

from __future__ import annotations

import datetime
import json
import uuid
from pathlib import Path

import numpy as np

from controller.kinematics import SEGMENTS
from controller.session_figures import mode_spans
from controller.session_read import read_frames, read_meta
from vpigeon.errors import VPigeonError

INSTALL_HINT = "install the NWB extra: pip install 'vpigeon[nwb]' (or pip install 'pynwb>=2.8,<5')"


def _pynwb():
    try:
        import pynwb
    except ImportError as exc:
        raise VPigeonError(f"NWB export needs pynwb, which is not installed ({exc})",
                           hint=INSTALL_HINT) from None
    return pynwb


def _start_time(meta: dict) -> datetime.datetime:
    try:
        t = datetime.datetime.fromisoformat(meta.get("started_utc") or "")
    except ValueError:
        t = datetime.datetime.now(datetime.timezone.utc)
    return t if t.tzinfo else t.replace(tzinfo=datetime.timezone.utc)


def _series(pynwb, name: str, data, t_s, unit: str, description: str, **kw):
    return pynwb.TimeSeries(name=name, data=data, timestamps=t_s, unit=unit, description=description, **kw)


def build_nwb(f: dict, meta: dict, source: str):
    """An in-memory ``pynwb.NWBFile`` of the session (frames ``f`` from ``read_frames``)."""
    pynwb = _pynwb()
    from pynwb.behavior import Position, SpatialSeries
    from pynwb.file import Subject
    t0 = int(meta.get("t0_ns") or 0)
    sec = lambda ns: (np.asarray(ns, np.float64) - t0) / 1e9  # noqa: E731
    provenance = {k: meta.get(k) for k in ("bundle", "bundle_sha256", "config_sha256", "calibration_sha256",
                                          "display", "versions", "seed", "mode")}
    nwb = pynwb.NWBFile(
        session_description=f"vpigeon virtual-pigeon stimulus session {Path(source).name}",
        identifier=str(uuid.uuid5(uuid.NAMESPACE_URL, f"vpigeon:{source}:{meta.get('started_utc')}")),
        session_start_time=_start_time(meta), experiment_description=meta.get("condition") or None,
        notes=meta.get("notes") or None, source_script="vpigeon session export --nwb",
        source_script_file_name="controller/session_nwb.py",
        data_collection=json.dumps(provenance, default=str),
        stimulus_notes=meta.get("config_text") or None)
    if meta.get("subject"):
        nwb.subject = Subject(subject_id=str(meta["subject"]))
    shown = (f["dropped"] == 0) & (f["presented_ns"] >= 0)
    t_shown = sec(f["presented_ns"][shown])
    nwb.add_acquisition(_series(pynwb, "presented_frames", f["frame_id"][shown], t_shown, "frame",
                                "frame id of each shown frame at its present time (host clock)"))
    sent = shown & (f["pulse_ns"] >= 0)
    nwb.add_acquisition(_series(pynwb, "sync_pulses", f["frame_id"][sent], sec(f["pulse_ns"][sent]), "frame",
                                "frame id of each sync pulse at the host time it was sent"))
    edge = shown & (f["device_pulse_host_ns"] >= 0)
    nwb.add_acquisition(_series(pynwb, "sync_pulse_edges", f["device_pulse_us"][edge],
                                sec(f["device_pulse_host_ns"][edge]), "microseconds",
                                "device clock time of each pulse's leading edge (ACK), at its "
                                "host-mapped time", conversion=1e-6))
    pd = f["photodiode_host_ns"] >= 0
    nwb.add_acquisition(_series(pynwb, "photodiode_edges", f["patch_on"][pd].astype(np.uint8),
                                sec(f["photodiode_host_ns"][pd]), "state",
                                "photodiode edge: 1 rising (patch on), 0 falling; host-mapped time"))
    behavior = nwb.create_processing_module("behavior", "the virtual bird's pose as shown")
    position = Position(name="Position")
    for s, seg in enumerate(SEGMENTS):
        position.add_spatial_series(SpatialSeries(
            name=seg, data=f["world_pos_mm"][shown, s, :].astype(np.float32), timestamps=t_shown,
            conversion=1e-3, unit="meters", reference_frame="rig world frame: mm, z up, floor z = 0 "
            "(docs/calibration.md)", description=f"{seg} position (stored in mm; conversion to metres)"))
    behavior.add(position)
    behavior.add(_series(pynwb, "segment_rotation", f["world_rot"][shown].astype(np.float32), t_shown,
                         "dimensionless", "rotation matrix (segment -> world) of body, head, left_foot, "
                         "right_foot; shape (T, 4, 3, 3)"))
    behavior.add(_series(pynwb, "pose_24dof", f["pose"][shown].astype(np.float32), t_shown, "mm or rad",
                         "the model's 24-dof representation frame (docs/data.md): per segment "
                         "3 translations (mm) and an exponential-map rotation (rad)"))
    period_s = float(meta.get("period_ns") or 0) / 1e9
    for mode, a, b in mode_spans(f):
        nwb.add_epoch(start_time=a * period_s, stop_time=b * period_s, tags=[mode])
    return nwb


def export_nwb(session: Path, out: Path) -> Path:
    """Write the session as NWB to ``out`` (replaced if it exists)."""
    pynwb = _pynwb()
    nwb = build_nwb(read_frames(session), read_meta(session), str(session))
    if out.exists():
        out.unlink()
    with pynwb.NWBHDF5IO(str(out), "w") as io:
        io.write(nwb)
    return out
