"""The newest tracking sample, handed from the tracker process to its reader through a seqlock.

One writer (the tracker process, :mod:`controller.tracking.proc`) and any number
of readers (the content process, once per slot) share one small buffer (a
``memfd``, or a ``bytearray`` in one process). The buffer holds only the
newest accepted sample: a reader wants the freshest pose, never a queue.

Seqlock: the writer makes the sequence word odd, writes the payload, then
makes it even again (``2 * samples written``); a reader copies the payload
between two reads of the sequence word and keeps the copy only when both
reads are equal and even. Each word is an aligned int64 or float64 and x86-64
neither reorders stores with stores nor loads with loads, so a kept copy is one
whole sample. The reader never waits: after a bounded number of tries (a
writer preempted mid-write) it reports contention and the caller uses the
sample it had.

Besides the sample the header holds the writer's counters (what it received,
accepted and rejected by reason; :data:`COUNTERS`), each written only by the
writer, read by anyone (the daemon's status, the session metadata).
"""

from __future__ import annotations

import numpy as np

#: int64 header words after the sequence word, written by the tracker only
COUNTERS = ("received", "accepted", "rejected_nan", "rejected_jump", "rejected_backwards",
            "rejected_shape", "source_gaps", "writer_pid", "connected")
_SEQ = 0
_HEADER = 1 + len(COUNTERS)
#: payload int64 words: the source's own sample counter, device (capture) time and receive time,
#: host monotonic ns
_INTS = ("source_index", "device_ns", "receive_ns")
POSE_LEN = 7  # x, y, z (mm, world frame), qw, qx, qy, qz
_READ_TRIES = 64


def buffer_nbytes() -> int:
    """Bytes of a sample buffer."""
    return 8 * (_HEADER + len(_INTS) + POSE_LEN)


class SampleBuffer:
    """Arrays over ``buffer`` (at least :func:`buffer_nbytes` bytes, zeroed = empty).

    Attributes
    ----------
    header : ndarray (1 + len(COUNTERS),) int64
        Sequence word, then :data:`COUNTERS`.
    ints : ndarray (3,) int64
        ``source_index``, ``device_ns``, ``receive_ns`` of the newest sample.
    pose : ndarray (7,) float64
        Its pose: position (mm) and unit quaternion (w, x, y, z).
    """

    def __init__(self, buffer):
        self.header = np.frombuffer(buffer, np.int64, _HEADER, 0)
        self.ints = np.frombuffer(buffer, np.int64, len(_INTS), 8 * _HEADER)
        self.pose = np.frombuffer(buffer, np.float64, POSE_LEN, 8 * (_HEADER + len(_INTS)))
        self._counter = {name: 1 + i for i, name in enumerate(COUNTERS)}

    # -- writer side ---------------------------------------------------------------------
    def publish(self, source_index: int, device_ns: int, receive_ns: int, pose) -> None:
        """Store one accepted sample (single writer); ``pose`` (7,) mm / quaternion."""
        seq = int(self.header[_SEQ])
        self.header[_SEQ] = seq + 1  # odd: a write is in progress
        self.ints[0], self.ints[1], self.ints[2] = source_index, device_ns, receive_ns
        self.pose[:] = pose
        self.header[_SEQ] = seq + 2

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to the writer's counter ``name`` (one of :data:`COUNTERS`)."""
        self.header[self._counter[name]] += n

    def set_counter(self, name: str, value: int) -> None:
        self.header[self._counter[name]] = value

    # -- reader side ---------------------------------------------------------------------
    @property
    def published(self) -> int:
        """Samples published so far (0: none yet)."""
        return int(self.header[_SEQ]) // 2

    def read_into(self, ints: np.ndarray, pose: np.ndarray) -> int:
        """Copy the newest sample into ``ints`` (3,) int64 and ``pose`` (7,) float64.

        Returns
        -------
        int
            Its sequence number (1 for the first sample published), 0 when none
            has been published, -1 when every try met a write in progress
            (``ints``/``pose`` are then unchanged).
        """
        header = self.header
        for _ in range(_READ_TRIES):
            before = int(header[_SEQ])
            if before & 1:
                continue
            if before == 0:
                return 0
            np.copyto(ints, self.ints)
            np.copyto(pose, self.pose)
            if int(header[_SEQ]) == before:
                return before // 2
        return -1

    def counters(self) -> dict[str, int]:
        """The writer's counters by name (and ``published``)."""
        out = {name: int(self.header[i]) for name, i in self._counter.items()}
        out["published"] = self.published
        return out
