"""The content side of the tracking input: which sample a closed-loop slot uses.

:class:`LiveTrack` reads the newest sample from the tracker's
:class:`controller.tracking.buffer.SampleBuffer` right before the content
engine computes a slot, and decides the slot's
:class:`controller.records.TrackState` from the sample's age at that moment:
``TRACKING`` when it arrived less than ``lost_after_ns`` ago, ``LOST`` when it
is older (the bird falls back to the open-loop gait), ``NO_SAMPLE`` before the
first. Everything it writes goes into the slot's tracking record
(:data:`controller.records.TRACK_INT_COLUMNS` / ``TRACK_FLOAT_COLUMNS``), which
is logged with the frame.

:class:`LoggedTrack` hands the content engine the logged record of each slot
instead, so :mod:`controller.replay` regenerates a closed-loop session bit for
bit: the behaviour sees the same state and the same float64 pose.
"""

from __future__ import annotations

import numpy as np

from controller.records import (TCOL_DEVICE, TCOL_POSE, TCOL_READ, TCOL_RECEIVE, TCOL_SEQ, TCOL_STATE,
                                TrackState)
from controller.tracking.buffer import SampleBuffer
from vpigeon.errors import SessionError


class LiveTrack:
    """The newest sample of a tracker, with its state decided at read time.

    Parameters
    ----------
    buffer : SampleBuffer
        The tracker's buffer (a view of its memfd in this process).
    lost_after_ns : int
        A sample older than this at read time is ``LOST``.
    clock : Clock
    """

    def __init__(self, buffer: SampleBuffer, lost_after_ns: int, clock):
        self.buffer, self.lost_after_ns, self.clock = buffer, int(lost_after_ns), clock
        self._ints = np.zeros(3, np.int64)  # (3,) source index, device ns, receive ns
        self._pose = np.zeros(7)
        self._seq = 0
        self.contended = 0  # reads that met a write in progress every try (the previous sample was used)

    def read(self, k: int, track_int: np.ndarray, track_float: np.ndarray) -> int:
        """Fill slot ``k``'s tracking record (state, sample times, pose); returns the state."""
        seq = self.buffer.read_into(self._ints, self._pose)
        now = self.clock.now_ns()
        if seq < 0:
            self.contended += 1
        else:
            self._seq = seq
        track_int[TCOL_READ] = now
        if self._seq == 0:
            track_int[TCOL_STATE], track_int[TCOL_SEQ] = TrackState.NO_SAMPLE, 0
            track_int[TCOL_DEVICE] = track_int[TCOL_RECEIVE] = -1
            track_float[TCOL_POSE] = 0.0
            return TrackState.NO_SAMPLE
        state = TrackState.LOST if now - self._ints[2] > self.lost_after_ns else TrackState.TRACKING
        track_int[TCOL_STATE], track_int[TCOL_SEQ] = state, self._seq
        track_int[TCOL_DEVICE], track_int[TCOL_RECEIVE] = self._ints[1], self._ints[2]
        track_float[TCOL_POSE] = self._pose
        return state


class LoggedTrack:
    """The logged tracking records of a session, by slot (replay).

    Parameters
    ----------
    frame_id : ndarray (n,) int64
        Slots with a tracking record.
    track_int : ndarray (n, len(TRACK_INT_COLUMNS)) int64
    track_float : ndarray (n, len(TRACK_FLOAT_COLUMNS)) float64
    """

    def __init__(self, frame_id: np.ndarray, track_int: np.ndarray, track_float: np.ndarray):
        self.row = {int(k): i for i, k in enumerate(frame_id)}
        self.track_int, self.track_float = track_int, track_float

    def read(self, k: int, track_int: np.ndarray, track_float: np.ndarray) -> int:
        i = self.row.get(int(k))
        if i is None:
            raise SessionError(f"frame {k} is in closed-loop mode but has no tracking record",
                               hint="the session log is incomplete (killed before its last flush?)")
        track_int[:] = self.track_int[i]
        track_float[TCOL_POSE] = self.track_float[i, TCOL_POSE]
        return int(track_int[TCOL_STATE])
