"""Fixed-size per-frame log records in a preallocated ring buffer.

The loop (single producer) fills one slot per frame and commits it; the
session-log writer thread (single consumer) copies committed slots out in
batches. All arrays are allocated once; writing a record allocates nothing
that outlives the call. If the writer falls a full ring behind, the oldest
records are overwritten and counted in ``overruns`` (the loop never blocks).
"""

from __future__ import annotations

import enum

import numpy as np

from firmware_bridge.pulses import PulseStatus


class Mode(enum.IntEnum):
    """What the bird does; the code is stored in every frame record (``flags[:, COL_MODE]``).

    The one list of modes: config, commands, the content engine, the log and
    the readers all take it from here.
    """

    GENERATE = 0
    PLAYBACK = 1
    HOLD = 2
    BLANK = 3
    CLOSEDLOOP = 4  # generate, steered by a behaviour towards/away from the tracked live bird

    @property
    def label(self) -> str:
        """The mode's name as written in configs, commands and logs (``"generate"``)."""
        return self.name.lower()

    @classmethod
    def parse(cls, name: str) -> "Mode":
        """The mode called ``name`` (``"generate"``); KeyError naming the modes otherwise."""
        member = cls.__members__.get(name.upper()) if isinstance(name, str) else None
        if member is None:
            raise KeyError(f"mode {name!r} is not one of {', '.join(m.label for m in cls)}")
        return member


#: mode names in code order (``("generate", "playback", "hold", "blank")``)
MODE_LABELS = tuple(m.label for m in Mode)
MODE_CODES = {m.label: int(m) for m in Mode}
MODE_NAMES = {int(m): m.label for m in Mode}


class DropReason(enum.IntEnum):
    """Why a slot was not presented (``flags[:, COL_DROP_REASON]``; 0 = presented)."""

    NONE = 0
    MISSED = 1        # the loop reached the slot after its deadline + threshold (skip batch)
    NOT_RENDERED = 2  # its frame was not finished at the deadline (render ahead fell behind)
    NO_CONTENT = 3    # its pose was not computed at the deadline (content process behind)
    MISSED_VBLANK = 4  # the frame before it flipped one or more vblanks late and took this slot's
    #                    vblank (a jump of the driver's vblank counter, MSC); dropped to stay on time


class PresentSource(enum.IntEnum):
    """Where a frame's ``presented_ns`` came from (``flags[:, COL_PRESENT_SOURCE]``; 0 = not shown)."""

    NONE = 0    # not presented (a dropped slot)
    HOST = 1    # host monotonic clock when the target's present returned (swap + glFinish; offscreen flush)
    DRIVER = 2  # the driver's flip time: UST of the vblank the swap happened at (GLX_OML_sync_control)


class TrackState(enum.IntEnum):
    """What the closed loop had of the live bird for a slot (``track_int[:, TCOL_STATE]``)."""

    NONE = 0       # the slot is not in closed-loop mode (no tracking record)
    TRACKING = 1   # a fresh sample was used; the behaviour steered the bird
    LOST = 2       # the newest sample was older than ``tracking.lost_after_ms``: open-loop generate
    NO_SAMPLE = 3  # no sample received yet: open-loop generate


#: int64 tracking columns of a closed-loop slot (``FrameRing.track_int``, ``ContentRing.track_int``):
#: its :class:`TrackState`, the behaviour's index in the rig config, and the sample it used:
#: the tracker's sequence number, its device time (capture, on the host clock), when the tracker
#: received it and when the content read it (host monotonic ns; -1 without a sample)
TRACK_INT_COLUMNS = ("track_state", "behaviour", "sample_seq", "sample_device_ns", "sample_receive_ns",
                     "sample_read_ns")
(TCOL_STATE, TCOL_BEHAVIOUR, TCOL_SEQ, TCOL_DEVICE, TCOL_RECEIVE, TCOL_READ) = range(len(TRACK_INT_COLUMNS))
#: float64 tracking columns: the live bird's pose in the world (arena) frame, mm and unit
#: quaternion (w, x, y, z), the behaviour's output for the slot (heading change added, rad;
#: the gait's speed scale; 1.0 while frozen) and, with ``tracking.head_perspective``, the eye the
#: camera was placed at (world mm; 0 without)
TRACK_FLOAT_COLUMNS = ("live_x_mm", "live_y_mm", "live_z_mm", "live_qw", "live_qx", "live_qy", "live_qz",
                       "turn_rad", "speed_scale", "freeze", "eye_x_mm", "eye_y_mm", "eye_z_mm")
TCOL_POSE = slice(0, 7)
TCOL_TURN, TCOL_SPEED, TCOL_FREEZE = 7, 8, 9
TCOL_EYE = slice(10, 13)


#: int64 columns of ``FrameRing.times``, in order (all host monotonic ns except the ids).
#: ``started_ns`` is when the loop woke for the slot; ``render_start_ns`` when its frame's
#: draw was submitted (before the deadline when rendered ahead); ``presented_ns`` when it
#: was shown; lateness is ``presented_ns - scheduled_ns``.
TIME_COLUMNS = ("frame_id", "model_frame", "scheduled_ns", "started_ns", "pose_ready_ns",
                "render_start_ns", "render_done_ns", "presented_ns", "pulse_ns")
(COL_FRAME, COL_MODEL_FRAME, COL_SCHEDULED, COL_STARTED, COL_POSE_READY, COL_RENDER_START,
 COL_RENDER_DONE, COL_PRESENTED, COL_PULSE) = range(len(TIME_COLUMNS))
#: uint8 columns of ``FrameRing.flags``: ``pulse_status`` is the outcome of the frame's sync
#: pulse (``firmware_bridge.pulses.PulseStatus``; ``NONE`` = not asked, e.g. a dropped slot);
#: ``present_source`` says which clock ``presented_ns`` is on (:class:`PresentSource`)
FLAG_COLUMNS = ("dropped", "mode", "patch_on", "drop_reason", "pulse_status", "present_source")
(COL_DROPPED, COL_MODE, COL_PATCH, COL_DROP_REASON, COL_PULSE_STATUS,
 COL_PRESENT_SOURCE) = range(len(FLAG_COLUMNS))
#: ``pulse_status`` of a frame whose pulse was not asked for (dropped, or a device without status)
PULSE_NOT_ASKED = int(PulseStatus.NONE)
#: value of a timestamp that did not happen (dropped frame: no render/present/pulse)
NO_TIME = -1


class FrameRing:
    """Preallocated ring of frame records.

    Parameters
    ----------
    capacity : int
        Number of records held.

    Attributes
    ----------
    times : ndarray (capacity, len(TIME_COLUMNS)) int64
        Columns :data:`TIME_COLUMNS`.
    flags : ndarray (capacity, len(FLAG_COLUMNS)) uint8
        Columns :data:`FLAG_COLUMNS`.
    pose : ndarray (capacity, 24) float32
        The 24-dof representation frame shown (un-normalised, mm / rad).
    world_pos_mm : ndarray (capacity, 4, 3) float32
    world_rot : ndarray (capacity, 4, 3, 3) float32
    track_int : ndarray (capacity, len(TRACK_INT_COLUMNS)) int64
    track_float : ndarray (capacity, len(TRACK_FLOAT_COLUMNS)) float64
        The closed loop's tracking record (``TrackState.NONE`` outside closed-loop mode).
    written, read : int
        Records committed by the producer / taken by the consumer so far.
    """

    def __init__(self, capacity: int = 8192):
        self.capacity = int(capacity)
        self.times = np.full((capacity, len(TIME_COLUMNS)), NO_TIME, dtype=np.int64)
        self.flags = np.zeros((capacity, len(FLAG_COLUMNS)), dtype=np.uint8)
        self.pose = np.zeros((capacity, 24), dtype=np.float32)
        self.world_pos_mm = np.zeros((capacity, 4, 3), dtype=np.float32)
        self.world_rot = np.zeros((capacity, 4, 3, 3), dtype=np.float32)
        self.track_int = np.zeros((capacity, len(TRACK_INT_COLUMNS)), dtype=np.int64)
        self.track_float = np.zeros((capacity, len(TRACK_FLOAT_COLUMNS)), dtype=np.float64)
        self.written = 0
        self.read = 0
        self.overruns = 0

    def slot(self) -> int:
        """Index of the slot the next record goes to (the producer fills it, then commits)."""
        return self.written % self.capacity

    def commit(self) -> None:
        """Publish the filled slot to the consumer."""
        self.written += 1

    def take(self) -> dict[str, np.ndarray] | None:
        """Copy out every committed, not yet taken record (consumer side).

        Returns
        -------
        dict or None
            ``times (n, len(TIME_COLUMNS))``, ``flags (n, len(FLAG_COLUMNS))``, ``pose (n, 24)``,
            ``world_pos_mm (n, 4, 3)``, ``world_rot (n, 4, 3, 3)``, ``track_int (n, 6)``,
            ``track_float (n, 13)``; None when empty.
        """
        end = self.written
        start = self.read
        if end - start > self.capacity:
            self.overruns += end - start - self.capacity
            start = end - self.capacity
        if end == start:
            return None
        idx = np.arange(start, end) % self.capacity
        batch = {"times": self.times[idx], "flags": self.flags[idx], "pose": self.pose[idx],
                 "world_pos_mm": self.world_pos_mm[idx], "world_rot": self.world_rot[idx],
                 "track_int": self.track_int[idx], "track_float": self.track_float[idx]}
        self.read = end
        return batch
