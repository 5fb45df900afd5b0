"""Window render target: fullscreen on a chosen monitor, vsync, via glfw.

Implements ``controller.interfaces.RenderTarget``. The window is created
fullscreen at the monitor's current video mode (so the refresh rate is the
monitor's own), with an OpenGL 3.3 core context, swap interval 1 (vsync) and
frames drawn into an offscreen (``settings.samples`` MSAA) framebuffer that
:meth:`WindowTarget.present` blits to the window, so :meth:`read_pixels`
returns the last frame at any time.

:meth:`WindowTarget.present` blits, swaps buffers, then ``glFinish`` (which, with
vsync on, returns once the swap has been queued to the display), then takes
the timestamp — "host monotonic ns after the swap". Events are polled there
too, so the window stays responsive without a per-frame Python allocation of
our own.

One process holds one kind of GL context: with Mesa, a GLX window cannot be
made current in a thread where a headless EGL context was current before
(X error BadAccess in X_GLXMakeCurrent), so run a window target and a
headless target in separate processes.

Monitors are chosen by index (``0`` = primary, order of ``list_monitors()``)
or by name (exact, else a unique case-insensitive substring).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import moderngl

from controller.render.scene import PigeonScene, RenderSettings, SceneTarget, make_framebuffer
from vpigeon.errors import RenderError

_NO_DISPLAY_HINT = ("run on the rig's X session (set DISPLAY), or under Xvfb for tests "
                    "(apt-get install -y xvfb)")


@dataclass(frozen=True)
class MonitorInfo:
    """One connected monitor as glfw reports it."""

    index: int
    name: str
    size_px: tuple[int, int]
    refresh_hz: int
    physical_size_mm: tuple[int, int]
    position_px: tuple[int, int]


def _glfw():
    """Import glfw and initialise it, or raise :class:`RenderError`."""
    try:
        import glfw
    except Exception as exc:  # ImportError or the shared library failing to load
        raise RenderError(f"the glfw package is unusable: {exc}",
                          hint="pip install 'glfw>=2.7' into the rig's venv") from exc
    ok, errors = _quiet(glfw.init)
    if not ok:
        raise RenderError(f"glfw could not initialise (no display server reachable){errors}",
                          hint=_NO_DISPLAY_HINT)
    return glfw


def _quiet(call, *args):
    """Run a glfw call, turning glfw's error warnings into text: (result, ": msg; ..." or "")."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = call(*args)
    messages = [str(w.message) for w in caught]
    return result, (": " + "; ".join(messages)) if messages else ""


def _monitor_info(glfw, index: int, monitor) -> MonitorInfo:
    mode = glfw.get_video_mode(monitor)
    name = glfw.get_monitor_name(monitor)
    name = name.decode() if isinstance(name, bytes) else str(name)
    return MonitorInfo(index, name, (int(mode.size.width), int(mode.size.height)),
                       int(mode.refresh_rate), tuple(glfw.get_monitor_physical_size(monitor)),
                       tuple(glfw.get_monitor_pos(monitor)))


def list_monitors() -> list[MonitorInfo]:
    """Connected monitors: index, name, resolution, refresh rate (primary first)."""
    glfw = _glfw()
    return [_monitor_info(glfw, i, m) for i, m in enumerate(glfw.get_monitors() or [])]


def _describe(monitors: list[MonitorInfo]) -> str:
    if not monitors:
        return "no monitors are connected"
    return "available: " + "; ".join(
        f"{m.index}: {m.name!r} {m.size_px[0]}x{m.size_px[1]} @ {m.refresh_hz} Hz" for m in monitors)


def select_monitor(monitors: list[MonitorInfo], choice: int | str) -> MonitorInfo:
    """Pick a monitor by index or by name; :class:`RenderError` lists the available ones."""
    if isinstance(choice, int) or (isinstance(choice, str) and choice.isdigit()):
        index = int(choice)
        if 0 <= index < len(monitors):
            return monitors[index]
        raise RenderError(f"monitor index {index} not found; {_describe(monitors)}",
                          hint="pick an index from `vpigeon preview --list-monitors`")
    exact = [m for m in monitors if m.name == choice]
    loose = [m for m in monitors if choice.lower() in m.name.lower()]
    if exact or len(loose) == 1:
        return (exact or loose)[0]
    what = "is ambiguous" if loose else "not found"
    raise RenderError(f"monitor {choice!r} {what}; {_describe(monitors)}",
                      hint="set display.monitor to a listed name or index")


class WindowTarget(SceneTarget):
    """Fullscreen ``RenderTarget`` on a monitor, locked to vsync.

    Parameters
    ----------
    monitor : int or str
        Index (0 = primary) or name of the monitor.
    settings : RenderSettings, optional
    clock : object with ``now_ns() -> int``, optional
        Time base of :meth:`present`; default ``time.monotonic_ns``.
    fullscreen : bool
        False opens an undecorated window of the monitor's size at its
        position instead (for desktops that refuse fullscreen).
    """

    def __init__(self, monitor: int | str = 0, settings: RenderSettings | None = None,
                 clock=None, fullscreen: bool = True):
        self._glfw = glfw = _glfw()
        handles = glfw.get_monitors() or []
        infos = [_monitor_info(glfw, i, m) for i, m in enumerate(handles)]
        self.monitor = select_monitor(infos, monitor)
        settings = settings or RenderSettings()
        self._window = self._open_window(handles[self.monitor.index], settings, fullscreen)
        self._clock = clock
        self.ctx = moderngl.create_context(require=330)
        width, height = glfw.get_framebuffer_size(self._window)
        self.size_px = (int(width), int(height))
        self.refresh_hz = self.monitor.refresh_hz
        self.scene = PigeonScene(self.ctx, self.size_px, settings)
        self.samples = min(int(settings.samples), self.ctx.max_samples)
        self._fbo = make_framebuffer(self.ctx, self.size_px, self.samples)
        self._resolved = (make_framebuffer(self.ctx, self.size_px, 0) if self.samples > 0
                          else self._fbo)
        self._closed = False

    def _open_window(self, handle, settings: RenderSettings, fullscreen: bool):
        glfw, info = self._glfw, self.monitor
        for hint, value in ((glfw.CONTEXT_VERSION_MAJOR, 3), (glfw.CONTEXT_VERSION_MINOR, 3),
                            (glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE),
                            (glfw.OPENGL_FORWARD_COMPAT, True), (glfw.SAMPLES, 0),
                            (glfw.REFRESH_RATE, info.refresh_hz or glfw.DONT_CARE),
                            (glfw.AUTO_ICONIFY, False),
                            (glfw.DECORATED, False)):
            glfw.window_hint(hint, value)
        window, errors = _quiet(glfw.create_window, info.size_px[0], info.size_px[1], "vpigeon",
                                handle if fullscreen else None, None)
        if not window:
            raise RenderError(f"cannot open an OpenGL 3.3 window on monitor {info.name!r}{errors}",
                              hint="check the GPU driver supports OpenGL 3.3 core on this display")
        if not fullscreen:
            glfw.set_window_pos(window, *info.position_px)
        glfw.make_context_current(window)
        glfw.swap_interval(1)
        glfw.set_input_mode(window, glfw.CURSOR, glfw.CURSOR_HIDDEN)
        return window

    def present(self) -> int:
        """Blit (MSAA resolve) to the window, swap (vsync), wait for the GPU; return host ns."""
        self.ctx.copy_framebuffer(self.ctx.screen, self._fbo)
        self._glfw.swap_buffers(self._window)
        self.ctx.finish()
        stamp = self._clock.now_ns() if self._clock is not None else time.monotonic_ns()
        self._glfw.poll_events()
        return stamp

    def present_slot(self, slot: int, patch_on: bool) -> int:
        """Show ring slot ``slot``: blit its framebuffer, draw the patch on the window, swap."""
        fbo = self._finish_slot(slot, patch_on)
        self.ctx.copy_framebuffer(self.ctx.screen, fbo)
        self._glfw.swap_buffers(self._window)
        self.ctx.finish()
        stamp = self._clock.now_ns() if self._clock is not None else time.monotonic_ns()
        self._glfw.poll_events()
        return stamp

    @property
    def should_close(self) -> bool:
        """True once the window manager asked the window to close."""
        return bool(self._glfw.window_should_close(self._window))

    def close(self) -> None:
        """Destroy the window and its context (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._release_ring()
        self.scene.release()
        self.ctx.release()
        self._glfw.destroy_window(self._window)
