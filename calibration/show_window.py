"""Calibration patterns shown in the rig's window target, labelled (``calibrate ... --show``).

``vpigeon calibrate display --show`` and ``gamma --show`` render their patterns
headless (EGL) and write the PNGs as before; then they show them on the rig's
monitor through the window target -- in a child process, because one process
holds either a headless EGL or a GLX window context (Mesa). Each image gets a
label burnt into its top-left corner (what it is, millimetres, the monitor's
name and resolution), away from the photodiode patch. Esc or closing the window
ends the show; Space, Enter or the right arrow go to the next image;
``--seconds`` moves on by itself (tests, unattended checks).

Run as ``python -m calibration.show_window --config RIG.toml [--seconds S] --label TEXT IMAGE.png ...``
(one ``--label`` per image, in order).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from vpigeon.errors import CalibrationError

_ADVANCE_KEYS = ("SPACE", "ENTER", "RIGHT")


def label_image(image: np.ndarray, text: str) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) uint8 with ``text`` on a black box in its top-left corner."""
    from PIL import Image, ImageDraw

    picture = Image.fromarray(np.ascontiguousarray(image))
    draw = ImageDraw.Draw(picture)
    box = draw.multiline_textbbox((6, 6), text)
    draw.rectangle((box[0] - 4, box[1] - 4, box[2] + 4, box[3] + 4), fill=(0, 0, 0))
    draw.multiline_text((6, 6), text, fill=(255, 255, 255))
    return np.asarray(picture, dtype=np.uint8).copy()


def fit_image(image: np.ndarray, size_px: tuple[int, int]) -> np.ndarray:
    """``image`` (h, w, 3) scaled by a whole factor, up or down (nearest: drive levels unchanged),
    centred on black in a (H, W, 3) frame of ``size_px``."""
    width, height = int(size_px[0]), int(size_px[1])
    h, w = image.shape[:2]
    factor = min(width // w, height // h)
    if factor >= 1:
        big = np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)
    else:  # larger than the frame: every n-th pixel
        step = max(-(-w // width), -(-h // height))
        big = image[::step, ::step]
    frame = np.zeros((height, width, 3), np.uint8)
    top, left = (height - big.shape[0]) // 2, (width - big.shape[1]) // 2
    frame[top:top + big.shape[0], left:left + big.shape[1]] = big
    return frame


def show(paths: list[Path], labels: list[str], config: Path | None, seconds: float | None) -> int:
    """Show each image in the rig config's window target until advanced; returns images shown."""
    from matplotlib import image as mpl_image

    from controller import config as rig_config
    from controller.render.window import WindowTarget

    cfg = rig_config.load(config) if config else rig_config.RigConfig()
    d = cfg.display
    target = WindowTarget(d.monitor or 0, fullscreen=d.fullscreen, size_px=(d.width_px, d.height_px),
                          mode_mismatch=d.mode_mismatch)
    glfw, state = target._glfw, {"next": False}

    def on_key(_window, key, _scancode, action, _mods):
        if action == glfw.PRESS and key == glfw.KEY_ESCAPE:
            target._request_close("Esc pressed in the window")
        elif action == glfw.PRESS and key in [getattr(glfw, f"KEY_{k}") for k in _ADVANCE_KEYS]:
            state["next"] = True

    glfw.set_key_callback(target._window, on_key)
    shown = 0
    try:
        for path, text in zip(paths, labels):
            image = (mpl_image.imread(path)[..., :3] * 255).round().astype(np.uint8)
            image = label_image(fit_image(image, target.size_px), text)
            end = None if seconds is None else time.monotonic() + seconds
            state["next"] = False
            print(f"showing {path} on monitor {target.monitor.qualified_name} "
                  "(Space: next, Esc: end)", flush=True)
            while not state["next"] and not target.should_close and (end is None or time.monotonic() < end):
                target.show_image(image)
                time.sleep(0.05)
            shown += 1
            if target.should_close:
                break
    finally:
        target.close()
    return shown


def show_in_window(paths: list[Path], labels: list[str], config: Path | None,
                   seconds: float | None = None) -> None:
    """Run :func:`show` in a child process (its own GL context); CalibrationError if it fails."""
    argv = [sys.executable, "-m", "calibration.show_window"]
    if config:
        argv += ["--config", str(config)]
    if seconds is not None:
        argv += ["--seconds", str(seconds)]
    for path, text in zip(paths, labels):
        argv += ["--label", text, str(path)]
    proc = subprocess.run(argv, stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()
        raise CalibrationError("--show: the window target could not show the pattern"
                               + (f" ({tail[-2] if len(tail) > 1 else tail[-1]})" if tail else ""),
                               hint="check DISPLAY and display.monitor (`vpigeon display list`), "
                                    "or leave out --show and view the PNG")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m calibration.show_window")
    p.add_argument("--config", type=Path)
    p.add_argument("--seconds", type=float)
    p.add_argument("--label", action="append", default=[])
    p.add_argument("images", nargs="+", type=Path)
    args = p.parse_args(argv)
    if len(args.label) != len(args.images):
        p.error("give one --label per image")
    from vpigeon.errors import VPigeonError
    try:
        show(args.images, args.label, args.config, args.seconds)
    except VPigeonError as exc:
        print(f"error: {exc}\nhint: {exc.hint}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
