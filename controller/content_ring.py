"""The content ring: per-slot poses computed ahead, in a buffer two processes can share.

The content of display slot ``k`` (what :class:`controller.modes.ContentEngine`
computes: the 24-dof frame, the world segment poses, the mode, the model frame
index) depends only on the bundle, the seed, ``k`` and the logged mode
changes, so it can be computed ahead of the deadline by another process
(:mod:`controller.content_proc`) while the loop presents earlier slots.

:class:`ContentRing` lays fixed arrays over one buffer (a ``memfd`` shared
with the content process, or a ``bytearray`` when the producer runs in the
same thread): slot ``k`` lives at row ``k % capacity``. One producer writes a
row, then publishes it by storing ``produced = k + 1``; one consumer reads
rows below ``produced`` and stores ``consumed`` when it is done with them; the
producer never writes row ``k`` while ``k - capacity >= consumed``. Each
counter has a single writer and is an aligned int64 (x86-64 stores are not
reordered with earlier stores, so a published row is complete).
"""

from __future__ import annotations

import numpy as np

from controller.records import TRACK_FLOAT_COLUMNS, TRACK_INT_COLUMNS, Mode

#: (name, dtype, per-slot shape) of the ring's arrays, in buffer order
FIELDS = (("slot", np.int64, ()), ("model_frame", np.int64, ()), ("ready_ns", np.int64, ()),
          ("mode", np.int64, ()), ("pose", np.float32, (24,)), ("world_pos_mm", np.float32, (4, 3)),
          ("world_rot", np.float32, (4, 3, 3)), ("track_int", np.int64, (len(TRACK_INT_COLUMNS),)),
          ("track_float", np.float64, (len(TRACK_FLOAT_COLUMNS),)), ("camera", np.int64, ()),
          ("view", np.float32, (4, 4)), ("proj", np.float32, (4, 4)))
_HEADER = ("produced", "consumed", "generation", "reserved")


def ring_nbytes(capacity: int) -> int:
    """Bytes of a ring of ``capacity`` slots (header included)."""
    per_slot = sum(np.dtype(dt).itemsize * int(np.prod(shape)) for _, dt, shape in FIELDS)
    return 8 * len(_HEADER) + capacity * per_slot


class ContentRing:
    """Arrays over ``buffer`` for ``capacity`` slots.

    Parameters
    ----------
    buffer : writable buffer
        At least :func:`ring_nbytes` (``capacity``) bytes (mmap of a memfd, or bytearray).
    capacity : int

    Attributes
    ----------
    slot, model_frame, ready_ns, mode : ndarray (capacity,) int64
        Display slot of each row; index of the latest model frame; host monotonic ns when
        the row was written; :class:`controller.records.Mode` code.
    pose : ndarray (capacity, 24) float32
        The 24-dof representation frame (un-normalised, mm / rad).
    world_pos_mm : ndarray (capacity, 4, 3) float32
    world_rot : ndarray (capacity, 4, 3, 3) float32
    track_int : ndarray (capacity, len(TRACK_INT_COLUMNS)) int64
    track_float : ndarray (capacity, len(TRACK_FLOAT_COLUMNS)) float64
        The slot's closed-loop tracking record (:mod:`controller.records`).
    camera : ndarray (capacity,) int64
    view, proj : ndarray (capacity, 4, 4) float32
        Head-tracked perspective: 1 where the slot has its own camera, and the camera.
    """

    def __init__(self, buffer, capacity: int):
        self.capacity = int(capacity)
        header = np.frombuffer(buffer, np.int64, len(_HEADER), 0)
        self._header = header
        offset = header.nbytes
        for name, dtype, shape in FIELDS:
            count = self.capacity * int(np.prod(shape))
            arr = np.frombuffer(buffer, dtype, count, offset).reshape(self.capacity, *shape)
            setattr(self, name, arr)
            offset += arr.nbytes

    # -- counters (single writer each) -------------------------------------------
    @property
    def produced(self) -> int:
        """Slots ``0 .. produced - 1`` are written (producer's counter)."""
        return int(self._header[0])

    @property
    def consumed(self) -> int:
        """Slots below ``consumed`` may be overwritten (consumer's counter)."""
        return int(self._header[1])

    @property
    def generation(self) -> int:
        """Session number the rows belong to (the producer bumps it at each session start)."""
        return int(self._header[2])

    def publish(self, produced: int) -> None:
        self._header[0] = produced

    def release(self, consumed: int) -> None:
        self._header[1] = consumed

    def reset(self, generation: int) -> None:
        """Producer side, at a session start: empty ring of session ``generation``."""
        self._header[0] = 0
        self._header[1] = 0
        self._header[2] = generation

    def has_room(self) -> bool:
        """True when the producer may write slot ``produced``."""
        return self.produced - self.consumed < self.capacity

    def write(self, k: int, engine, ready_ns: int) -> None:
        """Copy slot ``k`` of ``engine`` (after ``advance_to_slot(k)``) into its row; publish it."""
        i = k % self.capacity
        self.slot[i] = k
        self.model_frame[i] = engine.steps - 1
        self.mode[i] = engine.mode
        self.pose[i] = engine.frame
        self.world_pos_mm[i] = engine.out_pos_mm
        self.world_rot[i] = engine.out_rot
        self.track_int[i] = engine.track_int
        self.track_float[i] = engine.track_float
        camera = engine.camera
        self.camera[i] = camera is not None
        if camera is not None:
            self.view[i] = camera.view
            self.proj[i] = camera.proj
        self.ready_ns[i] = ready_ns
        self.publish(k + 1)


class InlineContent:
    """The content producer in the calling thread (render-ahead without a content process).

    Used by tests on a fake clock and where a second process is not wanted;
    :class:`controller.content_proc.ContentProcess` is the same seam across processes.

    Parameters
    ----------
    engine_factory : callable
        ``engine_factory() -> ContentEngine`` for a new session.
    capacity : int
        Ring slots.
    lead : int
        Slots computed ahead of the slot the loop needs next.
    clock : Clock
    """

    def __init__(self, engine_factory, capacity: int, lead: int, clock):
        self.lead = int(lead)
        self.ring = ContentRing(bytearray(ring_nbytes(capacity)), capacity)
        self.engine_factory, self.clock = engine_factory, clock
        self.engine = None
        self._generation = 0
        self._next_request = 0
        self.applied: list = []  # (request id, slot, model step) of mode changes applied
        self.refused: list = []  # (request id, error, hint): never here (inline changes apply or raise)

    def start(self, mode: str, seed: int, trial, behaviour: str | None = None) -> None:
        """New session: a fresh engine in ``mode`` from slot 0."""
        self.engine = self.engine_factory()
        self.engine.set_mode(mode, seed, trial, behaviour)
        self._generation += 1
        self.ring.reset(self._generation)

    def set_mode(self, mode: str, seed: int, trial, behaviour: str | None = None) -> int:
        """Apply a mode change at the next slot to compute; returns a request id.

        ``(request id, slot, model step)`` goes to :attr:`applied` at once.
        """
        self.engine.set_mode(mode, seed, trial, behaviour)
        self._next_request += 1
        self.applied.append((self._next_request, self.ring.produced, self.engine.steps))
        return self._next_request

    def poll(self) -> None:
        """Nothing to receive: changes apply at once."""

    def anchor(self, t0_ns: int, rate_hz: float) -> None:
        """Paced by the loop's :meth:`fill` calls instead of the schedule."""

    def wait_slot(self, slot: int, until_ns: int) -> bool:
        """Make ``slot`` (computing it here); True when it exists (else the clock is at ``until_ns``)."""
        self.fill(slot)
        if self.ring.produced > slot:
            return True
        self.clock.sleep_until_ns(until_ns)
        return False

    def fill(self, next_slot: int) -> None:
        """The loop needs ``next_slot`` next: compute up to ``lead`` slots past it (ring room allowing).

        A closed-loop slot is computed only from the slot the loop needs next on
        (``lead`` 1 there), so it reads the newest tracking sample as late as it can.
        """
        ring, engine = self.ring, self.engine
        up_to = next_slot + (1 if engine.mode == Mode.CLOSEDLOOP else self.lead)
        while ring.produced < up_to and ring.has_room():
            k = ring.produced
            engine.advance_to_slot(k)
            ring.write(k, engine, self.clock.now_ns())

    def stop(self) -> None:
        self.engine = None

    def close(self) -> None:
        self.engine = None
