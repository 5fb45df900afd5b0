"""Helpers of the display tests: a window target in its own process, X input and window queries.

A window target runs in a fresh interpreter, as on the rig: one process holds
either a GLX window or a headless EGL context (Mesa refuses a GLX make-current
after an EGL context was current in the same thread), and glfw opens one X
screen per process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def display_env(display: str) -> dict:
    env = dict(os.environ, DISPLAY=display, PYTHONPATH=ROOT + os.pathsep + os.path.join(ROOT, "tests"))
    env.pop("WAYLAND_DISPLAY", None)
    env.pop("NOTIFY_SOCKET", None)
    return env


def run_isolated(display: str, code: str, timeout_s: float = 120) -> dict:
    """Run ``code`` on ``display`` in a fresh interpreter; it prints one JSON line, returned parsed."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=display_env(display),
                          capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


#: prints where the target's X window is: its screen, root position and size, glfw's view
WINDOW_FACTS = """
    def window_facts(target):
        import glfw
        from Xlib import display as xdisplay
        d = xdisplay.Display(target.monitor.display)
        win = d.create_resource_object("window", glfw.get_x11_window(target._window))
        geom = win.get_geometry()
        screens = [i for i in range(d.screen_count()) if d.screen(i).root.id == geom.root.id]
        origin = geom.root.translate_coords(win, 0, 0)
        return {"screen": screens[0], "root_xy": [origin.x, origin.y],
                "window_px": [geom.width, geom.height], "framebuffer_px": list(target.size_px),
                "fullscreen": bool(glfw.get_window_monitor(target._window)),
                "cursor_hidden": target.cursor_hidden,
                "display_env": __import__("os").environ["DISPLAY"], "monitor": target.monitor.index}
"""


def press_key(display: str, keysym_name: str = "Escape") -> None:
    """Press and release a key through XTest on ``display`` (goes to the window under the pointer)."""
    from Xlib import X, XK
    from Xlib import display as xdisplay
    from Xlib.ext import xtest

    d = xdisplay.Display(display)
    try:
        code = d.keysym_to_keycode(XK.string_to_keysym(keysym_name))
        screen = d.screen()
        xtest.fake_input(d, X.MotionNotify, x=screen.width_in_pixels // 2, y=screen.height_in_pixels // 2)
        xtest.fake_input(d, X.KeyPress, code)
        d.sync()
        time.sleep(0.05)
        xtest.fake_input(d, X.KeyRelease, code)
        d.sync()
    finally:
        d.close()


def close_windows(display: str, title: str = "vpigeon") -> int:
    """Ask every top-level window called ``title`` to close (WM_DELETE_WINDOW), as a window manager does."""
    from Xlib import X
    from Xlib import display as xdisplay
    from Xlib.protocol import event

    d = xdisplay.Display(display)
    try:
        protocols, delete = d.intern_atom("WM_PROTOCOLS"), d.intern_atom("WM_DELETE_WINDOW")
        sent = 0
        for win in d.screen().root.query_tree().children:
            if win.get_wm_name() == title:
                win.send_event(event.ClientMessage(window=win, client_type=protocols,
                                                   data=(32, [delete, X.CurrentTime, 0, 0, 0])))
                sent += 1
        d.sync()
        return sent
    finally:
        d.close()
