"""The runtime seams of the rig (docs/ARCHITECTURE.md, "Runtime seams").

Narrow :class:`typing.Protocol` interfaces: the loop depends only on these,
so the real parts (``controller.render`` targets, ``firmware_bridge.host.
SyncClient``, ``controller.runtime_model.RuntimeModel``) and the simulated
ones are interchangeable.

The first three Protocols are the contract of ARCHITECTURE.md verbatim.
:class:`FrameModel` and :class:`SyncEventSource` are extensions (added by the
rig): the part of ``RuntimeModel`` and ``SyncClient`` the loop uses.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Clock(Protocol):
    """A monotonic clock the loop waits on (fake in tests)."""

    def now_ns(self) -> int:
        """Host monotonic time in ns."""
        ...

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Return at (or as soon as possible after) ``deadline_ns``."""
        ...


@runtime_checkable
class RenderTarget(Protocol):
    """A window or an offscreen framebuffer that draws the pigeon."""

    size_px: tuple[int, int]  # (width, height)

    def set_camera(self, view: np.ndarray, proj: np.ndarray) -> None:
        """``view``, ``proj``: (4, 4) float32, column-vector convention."""
        ...

    def set_gamma_lut(self, lut: np.ndarray) -> None:
        """``lut``: (L,) float32 in [0, 1], applied in the fragment shader."""
        ...

    def draw(self, pos_mm: np.ndarray, rot: np.ndarray, photodiode_on: bool) -> None:
        """``pos_mm`` (4, 3) and ``rot`` (4, 3, 3) float32 world segment poses."""
        ...

    def draw_blank(self, photodiode_on: bool) -> None:
        """Background (and photodiode patch) only."""
        ...

    def present(self) -> int:
        """Host monotonic ns after the swap (window) or frame complete (headless)."""
        ...

    def read_pixels(self) -> np.ndarray:
        """(H, W, 3) uint8 of the last frame, only on request."""
        ...

    def close(self) -> None:
        ...


@runtime_checkable
class SyncDevice(Protocol):
    """The sync-pulse device; ``firmware_bridge.host.SyncClient`` implements it."""

    def send_pulse(self, frame_id: int, presented_ns: int = -1) -> int:
        """Write the PULSE of ``frame_id`` now, from the calling (loop) thread, right after present.

        ``presented_ns`` is the host ns the frame was presented at (-1: now);
        the pulse's deadline counts from it.

        One non-blocking write; never blocks, never raises on I/O, never queues:
        a pulse that cannot go out now is not sent later. Returns a
        ``firmware_bridge.pulses.PulseStatus`` (an ``IntEnum``, stored as uint8 in
        the frame row): ``SENT`` or why not (``NO_DEVICE``, ``DISCONNECTED``,
        ``WOULD_BLOCK``, ``CONTENDED``, ``QUEUE_FULL``, ``CLOSED``). What later
        happened to a SENT pulse comes from ``drain_acks`` / ``drain_missing``.
        """
        ...

    def close(self) -> None:
        """Send STOP; outputs go low."""
        ...


@runtime_checkable
class FrameModel(Protocol):
    """The part of ``RuntimeModel`` the loop drives (extension).

    Outputs are un-normalised 24-dof representation frames (mm / rad).
    The loop reads the model frame rate from an ``fps`` attribute when the
    object has one (else from the rig config).
    """

    def reset(self, seed: int, history: np.ndarray | None) -> None:
        """Re-seed the noise generator; ``history`` (N, 24) un-normalised, lag 1 first."""
        ...

    def step_generate(self, out: np.ndarray) -> None:
        """Write the next generated frame into ``out`` (24,) float32."""
        ...

    def step_fillin(self, partial: np.ndarray, known: np.ndarray, out: np.ndarray) -> None:
        """Fill the dims where ``known`` (24,) bool is False; ``out`` (24,)."""
        ...


@runtime_checkable
class SyncEventSource(Protocol):
    """Optional: a sync device that reports ACK and photodiode events (extension).

    Each drain returns the events received since the last call as a list of
    tuples; the loop's log joins them to frames off the real-time path.
    """

    def drain_acks(self) -> list:
        """``[(frame_id, device_us, host_ns), ...]``."""
        ...

    def drain_photodiode(self) -> list:
        """``[(edge, device_us, host_ns), ...]``."""
        ...


@runtime_checkable
class RingRenderTarget(RenderTarget, Protocol):
    """A render target with a render-ahead ring (extension; ``loop.render_ahead`` >= 1).

    Slot ``j`` is drawn into framebuffer ``j % n``; the photodiode patch is
    drawn at present, when it is known (it alternates per presented frame).
    """

    def start_ring(self, n: int) -> None:
        """Allocate ``n`` framebuffers (render-ahead + 1)."""
        ...

    def render_slot(self, slot: int, pos_mm: np.ndarray, rot: np.ndarray, blank: bool) -> None:
        """Submit slot ``slot``'s frame, (4, 3) and (4, 3, 3) float32 poses; returns before it is done."""
        ...

    def slot_ready(self, slot: int, timeout_ns: int = 0) -> bool:
        """True when its frame is finished (waits up to ``timeout_ns``; 0 polls)."""
        ...

    def present_slot(self, slot: int, patch_on: bool) -> int:
        """Show its (finished) frame with the patch; host monotonic ns of the present."""
        ...


@runtime_checkable
class ContentSource(Protocol):
    """Per-slot content computed ahead into a ``ContentRing`` (extension; the pipelined loop).

    :class:`controller.content_proc.ContentProcess` (its own process) and
    :class:`controller.content_ring.InlineContent` (the calling thread) implement it.
    ``applied`` collects ``(request, slot, model_step)`` of mode changes, ``refused``
    ``(request, error, hint)``.
    """

    ring: object  # controller.content_ring.ContentRing
    applied: list
    refused: list

    def start(self, mode: str, seed: int, trial) -> None:
        """A new session from slot 0 in ``mode``."""
        ...

    def anchor(self, t0_ns: int, rate_hz: float) -> None:
        """Slot 0 is due at ``t0_ns``: pace by the schedule from now on."""
        ...

    def set_mode(self, mode: str, seed: int, trial) -> int:
        """Ask for a mode change at the next slot computed; returns a request id."""
        ...

    def poll(self) -> None:
        """Take replies (``applied``/``refused``) without blocking."""
        ...

    def fill(self, next_slot: int) -> None:
        """The loop needs ``next_slot`` next (and has released the rows below it)."""
        ...

    def stop(self) -> None:
        ...

    def close(self) -> None:
        ...
