"""Render ahead: a ring of framebuffers, each holding one frame rendered before its deadline.

Frame content depends only on the bundle, the seed, the slot and the logged
mode changes, so the loop can draw slot ``j`` several periods before its
deadline. :class:`RenderRing` holds ``n`` framebuffers; slot ``j`` goes into
framebuffer ``j % n``. :meth:`RenderRing.render` submits the bird (moderngl:
the vertex work runs in the calling thread) and puts a GL fence behind it;
llvmpipe's (or the GPU's) rasteriser finishes it in the background. At the
deadline the loop asks :meth:`RenderRing.ready` (a fence poll, no wait), then
the target presents it: the photodiode patch is drawn then, because it
alternates per *presented* frame, which is only known at the deadline.

Each framebuffer keeps its own partial-redraw state
(:class:`controller.render.dirty_rect.DirtyRect`, keyed by framebuffer), so
a ring frame is pixel for pixel the frame the serial path draws.
"""

from __future__ import annotations

import moderngl
import numpy as np

from controller.render.glsync import GLFences
from vpigeon.errors import RenderError


class RenderRing:
    """``n`` framebuffers of ``size_px`` on ``ctx``, drawn by ``scene``.

    Parameters
    ----------
    ctx : moderngl.Context
    scene : PigeonScene
    size_px : (int, int)
    n : int
        Frames that can be in flight or finished ahead (render-ahead + 1).
    make_fbo : callable
        ``make_fbo() -> moderngl.Framebuffer`` (the target's own kind: MSAA or not).
    """

    def __init__(self, ctx: moderngl.Context, scene, size_px: tuple[int, int], n: int, make_fbo):
        if n < 1:
            raise RenderError(f"render ring of {n} framebuffers", hint="use loop.render_ahead >= 0")
        self.ctx, self.scene, self.size_px, self.n = ctx, scene, size_px, int(n)
        self.fbos = [make_fbo() for _ in range(self.n)]
        self._fences = GLFences()
        self._handles = [0] * self.n  # (n,) GL sync handle of the frame in each framebuffer
        self._done = [False] * self.n  # (n,) fence seen signalled
        self.front: moderngl.Framebuffer | None = None  # the framebuffer presented last

    def render(self, i: int, pos_mm: np.ndarray, rot: np.ndarray, blank: bool) -> None:
        """Submit a frame into framebuffer ``i % n`` (no photodiode patch) and fence it."""
        i %= self.n
        fbo = self.fbos[i]
        if blank:
            self.scene.draw_blank(fbo, None)
        else:
            self.scene.draw(fbo, pos_mm, rot, None)
        self._fences.delete(self._handles[i])
        self._handles[i] = self._fences.fence()
        self._done[i] = False

    def ready(self, i: int, timeout_ns: int = 0) -> bool:
        """True when framebuffer ``i % n``'s frame is complete (waits up to ``timeout_ns``)."""
        i %= self.n
        if not self._done[i] and self._handles[i]:
            self._done[i] = self._fences.wait(self._handles[i], timeout_ns)
        return self._done[i]

    def finish(self, i: int, patch_on: bool) -> moderngl.Framebuffer:
        """Draw the photodiode patch into framebuffer ``i % n`` and make it the front one."""
        fbo = self.fbos[i % self.n]
        self.scene.draw_patch(fbo, patch_on)
        self.front = fbo
        return fbo

    def flush(self) -> None:
        """Start what was issued since the last fence (the patch) without waiting."""
        self._fences.flush()

    def release(self) -> None:
        for handle in self._handles:
            self._fences.delete(handle)
        self._handles = [0] * self.n
        for fbo in self.fbos:
            fbo.release()
        self.fbos = []
