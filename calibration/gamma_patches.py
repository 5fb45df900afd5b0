"""Full-screen level patches for photometer readings (``vpigeon calibrate gamma --write-patches``).

Each patch is a flat 8-bit image: gray (r = g = b) at 17 levels, and red,
green and blue alone at 9 levels. The level written in the CSV template is
the exact 8-bit value / 255 that the PNG holds, so the readings line up with
the drive levels the display really got.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

__all__ = ["GRAY_STEPS", "RGB_STEPS", "patch_images"]

GRAY_STEPS = 17
RGB_STEPS = 9
_CHANNEL_INDEX = {"r": 0, "g": 1, "b": 2}


def patch_images(resolution_px: tuple[int, int]) -> Iterator[tuple[str, str, float, np.ndarray]]:
    """Yield ``(file name, channel, level, image (H, W, 3) uint8)`` for every patch."""
    width, height = int(resolution_px[0]), int(resolution_px[1])
    for channel, steps in (("gray", GRAY_STEPS), ("r", RGB_STEPS), ("g", RGB_STEPS), ("b", RGB_STEPS)):
        for value in np.unique(np.round(np.linspace(0, 255, steps)).astype(np.uint8)):
            image = np.zeros((height, width, 3), np.uint8)
            if channel == "gray":
                image[:] = value
            else:
                image[..., _CHANNEL_INDEX[channel]] = value
            yield f"{channel}_{int(value):03d}.png", channel, float(value) / 255.0, image
