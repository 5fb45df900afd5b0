"""Flip times from the driver, missed vblanks, and a lost X connection (ctypes on glfw's GLX).

:class:`OmlFlips` -- ``GLX_OML_sync_control``: after ``glXSwapBuffers``,
``glXWaitForSbcOML(dpy, drawable, 0, &ust, &msc, &sbc)`` blocks until every
swap queued so far has happened and returns the UST (µs) and MSC (the vblank
counter) of the vblank the last one flipped at. With Mesa's DRI2/DRI3 UST is
``CLOCK_MONOTONIC``, the rig's clock; :meth:`OmlFlips.open` checks that (UST
within a second of ``time.monotonic_ns``) and declines otherwise. The extension
is taken only when ``glXQueryExtensionsString`` (what client *and* server
support) lists it: Mesa's llvmpipe under Xvfb lists it client-side only, so
there the window target falls back to the host time after swap + ``glFinish``
(:class:`controller.records.PresentSource` says which one each frame has).

:class:`FlipCounter` -- the stepper's view of the MSC: slot ``k`` should flip
at vblank ``offset + k``; a frame that flips ``m`` vblanks later took the
vblanks of the next ``m`` slots, which the stepper then drops
(``DropReason.MISSED_VBLANK``) so that the display is back on its slots.

:func:`watch_x_connection` -- Xlib's default reaction to a lost X server
(a killed server, a display that went away) is ``exit(1)`` inside whatever
call noticed it: no STOP to the sync device, no closed session log. libX11
>= 1.7 lets a program replace that exit (``XSetIOErrorExitHandler``); the
handler installed here only records the loss, the window target raises a
:class:`vpigeon.errors.RenderError` at its next present and the daemon shuts
down in its safe state.
"""

from __future__ import annotations

import ctypes
import logging
import time

from controller.records import PresentSource

logger = logging.getLogger(__name__)

_EXTENSION = "GLX_OML_sync_control"
_UST_TOLERANCE_NS = 1_000_000_000  # UST farther than this from CLOCK_MONOTONIC: another clock
_i64p = ctypes.POINTER(ctypes.c_int64)


def _libgl(keep_gil: bool):
    for name in ("libGL.so.1", "libGLX.so.0"):
        try:
            return ctypes.PyDLL(name) if keep_gil else ctypes.CDLL(name)
        except OSError:
            continue
    return None


def glx_extensions(dpy: int, screen: int) -> set[str]:
    """``glXQueryExtensionsString``: the GLX extensions usable on ``screen`` (client and server)."""
    gl = _libgl(keep_gil=True)
    if gl is None or not dpy:
        return set()
    query = gl.glXQueryExtensionsString
    query.restype, query.argtypes = ctypes.c_char_p, [ctypes.c_void_p, ctypes.c_int]
    text = query(dpy, screen) or b""
    return set(text.decode("ascii", "replace").split())


class OmlFlips:
    """Driver flip times of one GLX drawable (``GLX_OML_sync_control``).

    Parameters
    ----------
    dpy : int
        ``Display*`` (glfw's: ``glfw.get_x11_display()``).
    drawable : int
        The GLX drawable (``glfw.get_glx_window(window)``).
    """

    source = PresentSource.DRIVER

    def __init__(self, dpy: int, drawable: int):
        self._dpy, self._drawable = ctypes.c_void_p(dpy), ctypes.c_ulong(drawable)
        lookup = _libgl(keep_gil=True).glXGetProcAddressARB
        lookup.restype, lookup.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
        wait_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_ulong, ctypes.c_int64,
                                     _i64p, _i64p, _i64p)
        values_type = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_ulong, _i64p, _i64p,
                                        _i64p)
        # the prototype sets the GIL policy: a CFUNCTYPE call releases it, a PYFUNCTYPE call keeps it
        self._wait = wait_type(lookup(b"glXWaitForSbcOML"))  # blocks up to a period: releases the GIL
        self._values = values_type(lookup(b"glXGetSyncValuesOML"))
        self._ust, self._msc, self._sbc = ctypes.c_int64(), ctypes.c_int64(), ctypes.c_int64()
        self._refs = (ctypes.byref(self._ust), ctypes.byref(self._msc), ctypes.byref(self._sbc))

    @classmethod
    def open(cls, dpy: int, drawable: int, screen: int) -> "OmlFlips | None":
        """The flip source of ``drawable``, or None when the extension is absent or its UST is not ours."""
        if _EXTENSION not in glx_extensions(dpy, screen):
            return None
        flips = cls(dpy, drawable)
        ust_ns, _ = flips.sync_values()
        if ust_ns < 0 or abs(ust_ns - time.monotonic_ns()) > _UST_TOLERANCE_NS:
            logger.warning("%s: the driver's UST (%d ns) is not CLOCK_MONOTONIC; frames are "
                           "timed by the host clock after the swap", _EXTENSION, ust_ns)
            return None
        return flips

    def sync_values(self) -> tuple[int, int]:
        """(UST ns, MSC) of the latest vblank (-1, -1 when the call fails)."""
        if not self._values(self._dpy, self._drawable, *self._refs):
            return -1, -1
        return self._ust.value * 1000, self._msc.value

    def wait_for_swap(self) -> tuple[int, int]:
        """Block until every queued swap has flipped; (UST ns, MSC) of the last (-1, -1 on failure)."""
        if not self._wait(self._dpy, self._drawable, 0, *self._refs):
            return -1, -1
        return self._ust.value * 1000, self._msc.value


class FlipCounter:
    """Missed vblanks of presented slots, from the target's ``present_msc`` (stepper side).

    Targets without a vblank counter (headless, a window without the extension)
    never report a miss. The slot-to-vblank offset is taken from the first
    presented frame and lowered whenever a frame flips earlier relative to its
    slot (so a late first frame is not held against the rest).
    """

    def __init__(self, target):
        self._target = target if hasattr(target, "present_msc") else None
        self._has_source = hasattr(target, "present_source")
        self._offset: int | None = None

    def source(self) -> int:
        """The :class:`PresentSource` of the frame just presented."""
        return int(self._target.present_source) if self._has_source else PresentSource.HOST

    def missed(self, slot: int) -> int:
        """Vblanks slot ``slot``'s frame flipped after its own (0 = on its vblank, or unknown)."""
        target = self._target
        if target is None or target.present_msc < 0:
            return 0
        lag = target.present_msc - slot
        if self._offset is None or lag < self._offset:
            self._offset = lag
            return 0
        return lag - self._offset


_EXIT_HANDLER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)
_IO_HANDLER = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p)
_installed: list = []  # keeps the ctypes callbacks alive


def watch_x_connection(dpy: int, on_lost) -> bool:
    """Call ``on_lost(reason)`` instead of exiting when the X connection of ``dpy`` breaks.

    Returns False when this libX11 cannot (older than 1.7: then Xlib exits the
    process as before).
    """
    try:
        x11 = ctypes.CDLL("libX11.so.6")
        set_exit = x11.XSetIOErrorExitHandler
    except (OSError, AttributeError):
        return False
    set_exit.restype, set_exit.argtypes = None, [ctypes.c_void_p, _EXIT_HANDLER, ctypes.c_void_p]
    set_io = x11.XSetIOErrorHandler
    set_io.restype, set_io.argtypes = ctypes.c_void_p, [_IO_HANDLER]

    def quiet(_dpy):  # replaces Xlib's "XIO: fatal IO error" print; the daemon logs the reason
        return 0

    def lost(_dpy, _data):
        on_lost("the connection to the X server was lost (X server stopped, or the display went away)")

    handlers = (_IO_HANDLER(quiet), _EXIT_HANDLER(lost))
    _installed.append(handlers)
    set_io(handlers[0])
    set_exit(dpy, handlers[1], None)
    return True


def hide_cursor(dpy: int, window: int) -> bool:
    """Hide the pointer over ``window`` with XFixes (``XFixesHideCursor`` on glfw's connection).

    Used instead of glfw's invisible cursor: that one is an ARGB cursor made on
    the default screen, and Xvfb with several screens aborts (double free) when
    a client that set it on screen 1 disconnects. False when libXfixes is missing.
    """
    try:
        xfixes = ctypes.CDLL("libXfixes.so.3")
    except OSError:
        return False
    hide = xfixes.XFixesHideCursor
    hide.restype, hide.argtypes = None, [ctypes.c_void_p, ctypes.c_ulong]
    hide(dpy, window)
    return True
