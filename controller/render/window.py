"""Window render target: fullscreen on a chosen monitor (the rig) or a desktop window, via glfw.

Implements ``controller.interfaces.RingRenderTarget``. Frames are drawn into an
offscreen (``settings.samples`` MSAA) framebuffer or the render-ahead ring and
blitted to the window at present, so :meth:`read_pixels` returns the last
frame at any time.

Two ways (``display.fullscreen``):

- **fullscreen** (the rig): on the chosen monitor at its current video mode
  (its native refresh), cursor hidden (XFixes). ``display.width_px`` x ``height_px``
  must be that mode; a difference is refused, or warned about with
  ``display.mode_mismatch = "warn"`` (the frames then have the mode's size).
- **windowed** (a desktop): a decorated, movable window of ``width_px`` x
  ``height_px`` on the chosen monitor, the cursor visible. A framebuffer the
  window manager made another size is refused or warned about the same way.

Monitors come from :mod:`controller.render.monitors` (every X screen, every
RandR output). glfw opens one X screen, the one ``$DISPLAY`` names, so the
target points ``DISPLAY`` at the chosen monitor's screen (``:0.1``) before
glfw starts, and re-starts glfw when an earlier target used another screen.

Present: blit, ``glXSwapBuffers`` with swap interval 1, then the flip time:
from the driver when ``GLX_OML_sync_control`` is offered (:class:`
controller.render.flip.OmlFlips`: blocks until the flip, UST and MSC),
else ``glFinish`` and the host clock. :attr:`present_source` and
:attr:`present_msc` say which one the last frame got. Events are polled at
each present (and by :meth:`idle` between sessions): Esc or closing the window
calls :attr:`on_close` (the daemon shuts down); a lost X connection or an
unplugged monitor makes the next present raise :class:`RenderError`.

:meth:`session_timing` swaps for about a second at session start and returns
the measured refresh (:mod:`controller.render.refresh`), refused or warned
about per ``display.allow_refresh_mismatch``.

One process holds one kind of GL context: with Mesa, a GLX window cannot be
made current in a thread where a headless EGL context was current before, so
run a window target and a headless target in separate processes.
"""

from __future__ import annotations

import logging
import os
import time
import warnings
from fractions import Fraction

import moderngl
import numpy as np

from controller.records import PresentSource
from controller.render.flip import OmlFlips, hide_cursor, watch_x_connection
from controller.render.monitors import (NO_DISPLAY_HINT, MonitorInfo, list_monitors,  # noqa: F401
                                        select_monitor, split_display)
from controller.render.refresh import MEASURE_S, DisplayTiming, check_timing, measure_timing
from controller.render.scene import PigeonScene, RenderSettings, SceneTarget, make_framebuffer
from vpigeon.errors import RenderError

logger = logging.getLogger(__name__)
_WINDOW_OFFSET_PX = 40  # a desktop window's top-left corner from its monitor's
_glfw_display: list[str] = []  # the X display glfw was started on (one per process)


def _quiet(call, *args):
    """Run a glfw call, turning glfw's error warnings into text: (result, ": msg; ..." or "")."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = call(*args)
    messages = [str(w.message) for w in caught]
    return result, (": " + "; ".join(messages)) if messages else ""


def _glfw_on(display: str):
    """glfw started on X display ``display`` (``:0.1``), or :class:`RenderError`."""
    try:
        import glfw
    except Exception as exc:  # ImportError or the shared library failing to load
        raise RenderError(f"the glfw package is unusable: {exc}",
                          hint="pip install 'glfw>=2.7' into the rig's venv") from exc
    if _glfw_display and _glfw_display[0] != display:
        glfw.terminate()
        _glfw_display.clear()
    os.environ["DISPLAY"] = display  # glfw opens the screen DISPLAY names
    if hasattr(glfw, "PLATFORM") and hasattr(glfw, "init_hint"):
        glfw.init_hint(glfw.PLATFORM, glfw.PLATFORM_X11)
    ok, errors = _quiet(glfw.init)
    if not ok:
        raise RenderError(f"glfw could not open the X display {display}{errors}", hint=NO_DISPLAY_HINT)
    if not _glfw_display:
        _glfw_display.append(display)
    return glfw


def check_size(what: str, got: tuple[int, int], want: tuple[int, int], policy: str) -> None:
    """Refuse (``policy`` "refuse") or warn when the framebuffer is not the configured size."""
    if tuple(got) == tuple(want):
        return
    message = (f"{what} is {got[0]}x{got[1]} px but display.width_px x display.height_px is "
               f"{want[0]}x{want[1]}")
    if policy == "warn":
        logger.warning("%s; rendering at %dx%d (display.mode_mismatch = \"warn\")", message, *got)
        return
    raise RenderError(message, hint=f"set display.width_px = {got[0]} and display.height_px = "
                      f"{got[1]}, change the monitor's mode (xrandr), or set display.mode_mismatch "
                      "= \"warn\" to render at the size you get")


class WindowTarget(SceneTarget):
    """A vsync-locked window on a monitor (``RingRenderTarget``).

    Parameters
    ----------
    monitor : int or str
        Index, name, ``DISPLAY/NAME`` or EDID name (``vpigeon display list``).
    settings : RenderSettings, optional
    clock : object with ``now_ns() -> int``, optional
        Time base of the host timestamps; default ``time.monotonic_ns``. A clock
        with ``set_paced(bool)`` (``VsyncClock``) is told whether swaps wait for a vblank.
    fullscreen : bool
    size_px : (int, int), optional
        Configured size; None takes the monitor's mode (fullscreen) or 1280x720.
    mode_mismatch : str
        ``"refuse"`` or ``"warn"`` when the framebuffer is not ``size_px``.
    refresh_hz : float, optional
        ``display.refresh_hz`` for :meth:`session_timing` (default: the monitor's mode).
    allow_refresh_mismatch : bool
    """

    def __init__(self, monitor: int | str = 0, settings: RenderSettings | None = None, clock=None,
                 fullscreen: bool = True, size_px: tuple[int, int] | None = None,
                 mode_mismatch: str = "refuse", refresh_hz: float | None = None,
                 allow_refresh_mismatch: bool = False):
        monitors = list_monitors()
        self.monitor = select_monitor(monitors, monitor)
        self.fullscreen = bool(fullscreen)
        self._glfw = glfw = _glfw_on(self.monitor.display)
        self._handle = self._glfw_monitor()
        settings = settings or RenderSettings()
        want = tuple(size_px) if size_px else (self.monitor.size_px if fullscreen else (1280, 720))
        if fullscreen:
            check_size(f"monitor {self.monitor.qualified_name}'s mode", self.monitor.size_px, want,
                       mode_mismatch)
        self.requested_px = want
        self._window = self._open_window(settings, self.monitor.size_px if fullscreen else want)
        self._clock = clock
        self.ctx = moderngl.create_context(require=330)
        self.size_px = tuple(int(v) for v in glfw.get_framebuffer_size(self._window))
        check_size("the window's framebuffer", self.size_px, want, mode_mismatch)
        self.refresh_hz = self.monitor.refresh_hz
        self.configured_hz = float(refresh_hz or self.monitor.refresh_hz or 60.0)
        self.allow_refresh_mismatch = bool(allow_refresh_mismatch)
        self.scene = PigeonScene(self.ctx, self.size_px, settings)
        self.samples = min(int(settings.samples), self.ctx.max_samples)
        self._fbo = make_framebuffer(self.ctx, self.size_px, self.samples)
        self._resolved = (make_framebuffer(self.ctx, self.size_px, 0) if self.samples > 0 else self._fbo)
        self.present_source = int(PresentSource.HOST)
        self.present_msc = -1
        self.timing: DisplayTiming | None = None
        self.on_close = None  # callable(reason) -- the daemon's shutdown
        self.close_reason: str | None = None
        self.lost: str | None = None
        self._closed = False
        dpy = glfw.get_x11_display()
        self.flips = OmlFlips.open(dpy, glfw.get_glx_window(self._window), self.monitor.screen)
        watch_x_connection(dpy, self._display_lost)
        self._install_callbacks()
        logger.info("window target: %s on monitor %d %r (%s) %dx%d, %s; flip times from %s",
                    "fullscreen" if fullscreen else "windowed", self.monitor.index, self.monitor.name,
                    self.monitor.display, *self.size_px, self.ctx.info.get("GL_RENDERER", "?"),
                    "the driver (GLX_OML_sync_control)" if self.flips else "the host clock after swap")

    # -- opening ---------------------------------------------------------------------------
    def _glfw_monitor(self):
        """glfw's handle of the chosen monitor (matched by RandR output, else by index in its screen)."""
        glfw = self._glfw
        handles = glfw.get_monitors() or []
        for handle in handles:
            if self.monitor.output_id and getattr(glfw, "get_x11_monitor", None) \
                    and glfw.get_x11_monitor(handle) == self.monitor.output_id:
                return handle
        same_screen = [m for m in list_monitors() if m.screen == self.monitor.screen]
        position = [m.index for m in same_screen].index(self.monitor.index)
        if position >= len(handles):
            raise RenderError(f"glfw does not see monitor {self.monitor.qualified_name}",
                              hint="check `vpigeon display list` and the X server's RandR setup")
        return handles[position]

    def _open_window(self, settings: RenderSettings, size: tuple[int, int]):
        glfw, info = self._glfw, self.monitor
        glfw.default_window_hints()
        mode = glfw.get_video_mode(self._handle)
        for hint, value in ((glfw.CONTEXT_VERSION_MAJOR, 3), (glfw.CONTEXT_VERSION_MINOR, 3),
                            (glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE),
                            (glfw.OPENGL_FORWARD_COMPAT, True), (glfw.SAMPLES, 0),
                            (glfw.REFRESH_RATE, int(mode.refresh_rate) or glfw.DONT_CARE),
                            (glfw.AUTO_ICONIFY, False), (glfw.RESIZABLE, False),
                            (glfw.DECORATED, not self.fullscreen)):
            glfw.window_hint(hint, value)
        window, errors = _quiet(glfw.create_window, size[0], size[1], "vpigeon",
                                self._handle if self.fullscreen else None, None)
        if not window:
            raise RenderError(f"cannot open an OpenGL 3.3 window on monitor {info.qualified_name}{errors}",
                              hint="check the GPU driver supports OpenGL 3.3 core on this display")
        if not self.fullscreen:
            glfw.set_window_pos(window, info.position_px[0] + _WINDOW_OFFSET_PX,
                                info.position_px[1] + _WINDOW_OFFSET_PX)
        glfw.make_context_current(window)
        glfw.swap_interval(1)
        self.cursor_hidden = False
        if self.fullscreen:
            self.cursor_hidden = hide_cursor(glfw.get_x11_display(), glfw.get_x11_window(window))
            if not self.cursor_hidden:
                glfw.set_input_mode(window, glfw.CURSOR, glfw.CURSOR_HIDDEN)
                self.cursor_hidden = True
        return window

    def _install_callbacks(self) -> None:
        glfw = self._glfw

        def on_key(_window, key, _scancode, action, _mods):
            if key == glfw.KEY_ESCAPE and action == glfw.PRESS:
                self._request_close("Esc pressed in the window")

        def on_close(_window):
            self._request_close("the window was closed")

        def on_monitor(handle, event):
            if event == glfw.DISCONNECTED and _same(handle, self._handle):
                self._display_lost(f"monitor {self.monitor.qualified_name} was disconnected")

        self._callbacks = (on_key, on_close, on_monitor)
        glfw.set_key_callback(self._window, on_key)
        glfw.set_window_close_callback(self._window, on_close)
        glfw.set_monitor_callback(on_monitor)

    def _request_close(self, reason: str) -> None:
        if self.close_reason is None:
            self.close_reason = reason
            logger.info("window target: %s; ending the session", reason)
            if self.on_close is not None:
                self.on_close(reason)

    def _display_lost(self, reason: str) -> None:
        if self.lost is None:
            self.lost = reason

    # -- presenting ------------------------------------------------------------------------
    def _swap(self) -> int:
        """Swap, then the flip time (driver) or glFinish + host time; poll events."""
        self._glfw.swap_buffers(self._window)
        flips = self.flips
        stamp = -1
        if flips is not None:
            stamp, self.present_msc = flips.wait_for_swap()
        if stamp >= 0:
            self.present_source = PresentSource.DRIVER
        else:
            self.ctx.finish()
            stamp = self._clock.now_ns() if self._clock is not None else time.monotonic_ns()
            self.present_source, self.present_msc = PresentSource.HOST, -1
        self._glfw.poll_events()
        self._raise_if_lost()
        return stamp

    def present(self) -> int:
        """Blit (MSAA resolve) the last drawn frame to the window and swap; return its present ns."""
        self.ctx.copy_framebuffer(self.ctx.screen, self._fbo)
        return self._swap()

    def present_slot(self, slot: int, patch_on: bool) -> int:
        """Show ring slot ``slot``: draw the patch, blit its framebuffer to the window, swap."""
        fbo = self._finish_slot(slot, patch_on)
        self.ctx.copy_framebuffer(self.ctx.screen, fbo)
        return self._swap()

    def show_image(self, image: np.ndarray) -> int:
        """Present a still ``image`` (H, W, 3) uint8, row 0 at the top, of the framebuffer's size.

        For calibration patterns (``vpigeon calibrate display|gamma --show``); allocates.
        """
        height, width = image.shape[:2]
        if (width, height) != tuple(self.size_px):
            raise RenderError(f"the image is {width}x{height} px but the window's framebuffer is "
                              f"{self.size_px[0]}x{self.size_px[1]}",
                              hint="make the pattern at the display's resolution (--resolution)")
        texture = self.ctx.texture((width, height), 3, np.ascontiguousarray(image[::-1]).tobytes(),
                                   alignment=1)
        source = self.ctx.framebuffer(color_attachments=[texture])
        try:
            self.ctx.copy_framebuffer(self.ctx.screen, source)
            return self._swap()
        finally:
            source.release()
            texture.release()

    def idle(self) -> None:
        """Between sessions: poll the window's events (Esc, close); a lost display raises."""
        if not self._closed and self.lost is None:
            self._glfw.poll_events()
        self._raise_if_lost()

    def _raise_if_lost(self) -> None:
        if self.lost is not None:
            raise RenderError(f"display lost: {self.lost}",
                              hint="reconnect the monitor / restart the X server, then restart the "
                                   "daemon (the session was ended in its safe state)")

    # -- session start ---------------------------------------------------------------------
    def measure_swaps(self, seconds: float = MEASURE_S) -> DisplayTiming:
        """Swap blank frames for ``seconds``; the measured refresh (not yet checked)."""
        limit = int(seconds * max(self.configured_hz, 1.0) * 2) + 8
        times, mscs = np.full(limit, -1, np.int64), np.full(limit, -1, np.int64)
        end = time.monotonic_ns() + int(seconds * 1e9)
        n = 0
        while n < limit and (n < 8 or time.monotonic_ns() < end):
            self.draw_blank(False)
            times[n] = self.present()
            mscs[n] = self.present_msc
            n += 1
        driver = self.present_source == PresentSource.DRIVER and bool(np.all(mscs[:n] >= 0))
        return measure_timing(times[:n], mscs[:n] if driver else None, self.configured_hz,
                              self._mode_rate())

    def session_timing(self) -> DisplayTiming:
        """Measure the refresh at session start, refuse/warn on a mismatch (RenderError), keep it."""
        timing = check_timing(self.measure_swaps(), self.allow_refresh_mismatch,
                              repr(self.monitor.qualified_name))
        set_paced = getattr(self._clock, "set_paced", None)
        if set_paced is not None:
            set_paced(timing.paced)
        self.timing = timing
        return timing

    def _mode_rate(self) -> Fraction | None:
        rate = self.monitor.refresh_hz
        return Fraction(rate).limit_denominator(1_000_000) if rate else None

    # -- facts, closing --------------------------------------------------------------------
    @property
    def should_close(self) -> bool:
        """True once Esc was pressed or the window manager asked the window to close."""
        return self.close_reason is not None or bool(self._glfw.window_should_close(self._window))

    def describe(self) -> dict:
        """JSON-ready facts for the session metadata: monitor identity, framebuffer, flip source."""
        info = self.ctx.info
        return {"kind": "window", "fullscreen": self.fullscreen, "framebuffer_px": list(self.size_px),
                "requested_px": list(self.requested_px), "monitor_info": self.monitor.as_dict(),
                "x_display": self.monitor.display, "swap_interval": 1,
                "flip_times": "driver (GLX_OML_sync_control)" if self.flips else "host after swap",
                "gl_renderer": info.get("GL_RENDERER"), "gl_version": info.get("GL_VERSION"),
                "timing": None if self.timing is None else self.timing.as_dict()}

    def close(self) -> None:
        """Destroy the window and its context (idempotent; after a lost display only forgets them)."""
        if self._closed:
            return
        self._closed = True
        if self.lost is not None:  # the X connection is gone: GL/X calls would fail or block
            return
        self._release_ring()
        self.scene.release()
        self.ctx.release()
        self._glfw.destroy_window(self._window)


def _same(a, b) -> bool:
    """Whether two glfw monitor handles (ctypes pointers) are the same monitor."""
    import ctypes
    try:
        return ctypes.addressof(a.contents) == ctypes.addressof(b.contents)
    except (ValueError, AttributeError):
        return a == b
