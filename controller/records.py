"""Fixed-size per-frame log records in a preallocated ring buffer.

The loop (single producer) fills one slot per frame and commits it; the
session-log writer thread (single consumer) copies committed slots out in
batches. All arrays are allocated once; writing a record allocates nothing
that outlives the call. If the writer falls a full ring behind, the oldest
records are overwritten and counted in ``overruns`` (the loop never blocks).
"""

from __future__ import annotations

import numpy as np

#: int64 columns of ``FrameRing.times``, in order (all host monotonic ns except the ids)
TIME_COLUMNS = ("frame_id", "model_frame", "scheduled_ns", "started_ns", "pose_ready_ns",
                "render_done_ns", "presented_ns", "pulse_ns")
(COL_FRAME, COL_MODEL_FRAME, COL_SCHEDULED, COL_STARTED, COL_POSE_READY,
 COL_RENDER_DONE, COL_PRESENTED, COL_PULSE) = range(len(TIME_COLUMNS))
#: uint8 columns of ``FrameRing.flags``
FLAG_COLUMNS = ("dropped", "mode", "patch_on")
COL_DROPPED, COL_MODE, COL_PATCH = range(len(FLAG_COLUMNS))
MODE_CODES = {"generate": 0, "playback": 1, "hold": 2, "blank": 3}
MODE_NAMES = {v: k for k, v in MODE_CODES.items()}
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
    times : ndarray (capacity, 8) int64
        Columns :data:`TIME_COLUMNS`.
    flags : ndarray (capacity, 3) uint8
        Columns :data:`FLAG_COLUMNS`.
    pose : ndarray (capacity, 24) float32
        The 24-dof representation frame shown (un-normalised, mm / rad).
    world_pos_mm : ndarray (capacity, 4, 3) float32
    world_rot : ndarray (capacity, 4, 3, 3) float32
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
            ``times (n, 8)``, ``flags (n, 3)``, ``pose (n, 24)``,
            ``world_pos_mm (n, 4, 3)``, ``world_rot (n, 4, 3, 3)``; None when empty.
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
                 "world_pos_mm": self.world_pos_mm[idx], "world_rot": self.world_rot[idx]}
        self.read = end
        return batch
