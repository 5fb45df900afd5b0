"""Headless render target: an EGL standalone context and an offscreen framebuffer.

Implements ``controller.interfaces.RenderTarget``. The bird is drawn into a
(multisampled, when ``settings.samples > 0``) colour + depth framebuffer.
:meth:`HeadlessTarget.present` waits for the GPU (``ctx.finish()``) and then
takes the timestamp. Pixels are read back only when asked
(:meth:`HeadlessTarget.read_pixels`: MSAA resolve + readback, allocates).
By default only the bird's screen rectangle is redrawn each frame
(``RenderSettings.dirty_rect``; see :mod:`controller.render.scene`).

moderngl sends GL calls to the context that is current in the thread, which
is the one created last: with two targets in one process, make a target's
context current before using it (``with target.ctx: ...``).

On llvmpipe (software OpenGL) the rasteriser's threads are set by the
environment variable ``LP_NUM_THREADS``, read when the context is created;
this module sets nothing (see docs/performance.md, "Render").
"""

from __future__ import annotations

import time

import moderngl

from controller.render.scene import PigeonScene, RenderSettings, SceneTarget, make_framebuffer
from vpigeon.errors import RenderError


class _MonotonicNs:
    """Default clock: ``time.monotonic_ns`` (pass the rig's Clock to share its time base)."""

    @staticmethod
    def now_ns() -> int:
        return time.monotonic_ns()


def create_egl_context() -> moderngl.Context:
    """A standalone OpenGL 3.3+ context through EGL, or :class:`RenderError`."""
    try:
        return moderngl.create_standalone_context(require=330, backend="egl")
    except Exception as exc:  # moderngl/glcontext raise plain Exceptions
        raise RenderError(f"cannot create a headless EGL OpenGL 3.3 context: {exc}") from exc


def egl_available() -> bool:
    """True when a headless EGL OpenGL 3.3 context can be created here."""
    try:
        create_egl_context().release()
    except RenderError:
        return False
    return True


class HeadlessTarget(SceneTarget):
    """Offscreen ``RenderTarget`` of ``size_px`` = (width, height) pixels.

    Parameters
    ----------
    size_px : (int, int)
    settings : RenderSettings, optional
    clock : object with ``now_ns() -> int``, optional
        Time base of :meth:`present` (the rig's ``Clock``); default monotonic.
    """

    def __init__(self, size_px: tuple[int, int] = (1280, 720),
                 settings: RenderSettings | None = None, clock=None):
        width, height = int(size_px[0]), int(size_px[1])
        if width < 1 or height < 1:
            raise RenderError(f"render size {size_px} is not positive",
                              hint="use a resolution like 1280x720")
        self.size_px = (width, height)
        self._clock = clock or _MonotonicNs()
        self.ctx = create_egl_context()
        settings = settings or RenderSettings()
        samples = min(int(settings.samples), self.ctx.max_samples)
        self._fbo = make_framebuffer(self.ctx, self.size_px, samples)
        self._resolved = make_framebuffer(self.ctx, self.size_px, 0) if samples > 0 else self._fbo
        self.scene = PigeonScene(self.ctx, self.size_px, settings)
        self.samples = samples
        self._closed = False

    def present(self) -> int:
        """Wait until the frame is complete (``ctx.finish()``); return host monotonic ns."""
        self.ctx.finish()
        return self._clock.now_ns()

    def present_slot(self, slot: int, patch_on: bool) -> int:
        """Show ring slot ``slot`` (its frame complete: :meth:`slot_ready`): draw the patch, flush.

        Offscreen there is no swap: the frame is final once its fence has
        signalled and the patch (a scissored clear) is queued. Returns host ns.
        """
        self._finish_slot(slot, patch_on)
        self.ring.flush()
        return self._clock.now_ns()

    def close(self) -> None:
        """Release the GL objects and the context (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._release_ring()
        self.scene.release()
        for fbo in {self._fbo, self._resolved}:
            fbo.release()
        self.ctx.release()

    def __enter__(self) -> "HeadlessTarget":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
