"""GL fence objects through ctypes: know when a frame is finished without holding the GIL.

moderngl has no sync objects, and every moderngl call holds the GIL for its
whole duration: ``ctx.finish()`` on llvmpipe holds it for the 2-4 ms the
rasteriser threads take (measured: a second Python thread saw gaps of
5.9 ms median while one thread did draw + finish in a loop). So the render-ahead
ring submits a frame with moderngl (the vertex work, ~0.6-0.9 ms, in the loop
thread), then puts a fence behind it here; ``glFlush`` starts the rasteriser
threads and the loop goes on. Polling a fence costs ~20 µs.

The quick calls (fence, flush, poll) keep the GIL (``ctypes.PyDLL``): a
plain ctypes call releases it, and getting it back from a lower-priority
thread that was preempted while holding it can take milliseconds (priority
inversion through the GIL). Only a wait with a timeout releases it.

The GL entry points come from glvnd's ``libOpenGL.so.0`` (it dispatches to the
context current in the calling thread, EGL or GLX alike), else ``libGL.so.1``.
"""

from __future__ import annotations

import ctypes

from vpigeon.errors import RenderError

GL_SYNC_GPU_COMMANDS_COMPLETE = 0x9117
GL_SYNC_FLUSH_COMMANDS_BIT = 0x00000001
GL_ALREADY_SIGNALED = 0x911A
GL_TIMEOUT_EXPIRED = 0x911B
GL_CONDITION_SATISFIED = 0x911C
GL_WAIT_FAILED = 0x911D
_DONE = (GL_ALREADY_SIGNALED, GL_CONDITION_SATISFIED)
_LIBRARIES = ("libOpenGL.so.0", "libGL.so.1")


def _load_gl(keep_gil: bool) -> ctypes.CDLL:
    errors = []
    for name in _LIBRARIES:
        try:
            return ctypes.PyDLL(name) if keep_gil else ctypes.CDLL(name)
        except OSError as exc:
            errors.append(f"{name}: {exc}")
    raise RenderError("no OpenGL library for fences (" + "; ".join(errors) + ")",
                      hint="apt-get install libopengl0 libgl1 (glvnd)")


class GLFences:
    """``glFenceSync`` / ``glClientWaitSync`` / ``glDeleteSync`` on the current context.

    One instance per context; call every method with that context current.
    """

    def __init__(self) -> None:
        quick, slow = _load_gl(keep_gil=True), _load_gl(keep_gil=False)
        self._fence = quick.glFenceSync
        self._fence.restype, self._fence.argtypes = ctypes.c_void_p, [ctypes.c_uint, ctypes.c_uint]
        self._poll, self._wait = quick.glClientWaitSync, slow.glClientWaitSync
        for fn in (self._poll, self._wait):
            fn.restype = ctypes.c_uint
            fn.argtypes = [ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint64]
        self._delete = quick.glDeleteSync
        self._delete.restype, self._delete.argtypes = None, [ctypes.c_void_p]
        self._flush = quick.glFlush
        self._flush.restype, self._flush.argtypes = None, []

    def fence(self) -> int:
        """Insert a fence after the commands issued so far and flush them (starts the GPU work).

        Returns
        -------
        int
            The sync handle (non-zero).
        """
        handle = self._fence(GL_SYNC_GPU_COMMANDS_COMPLETE, 0)
        if not handle:
            raise RenderError("glFenceSync failed (no current OpenGL 3.2+ context?)")
        self._flush()
        return handle

    def wait(self, handle: int, timeout_ns: int) -> bool:
        """True once the fenced commands are complete; waits up to ``timeout_ns`` (0 = poll)."""
        call = self._wait if timeout_ns > 0 else self._poll  # waiting releases the GIL, polling not
        result = call(handle, 0, max(int(timeout_ns), 0))
        if result == GL_WAIT_FAILED:
            raise RenderError("glClientWaitSync failed (the OpenGL context was lost?)")
        return result in _DONE

    def flush(self) -> None:
        """``glFlush``: start executing the commands issued so far (no wait)."""
        self._flush()

    def delete(self, handle: int) -> None:
        if handle:
            self._delete(handle)
