"""Golden images of the reference poses, compared tolerantly; the compare must catch real changes.

Regenerate the PNGs in tests/golden/ after an intended change of the bird's
look with::

    VPIGEON_UPDATE_GOLDEN=1 .venv/bin/pytest tests/test_render_golden.py
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from controller.render.camera import orbit_camera
from controller.render.headless import HeadlessTarget, egl_available
from controller.render.image_compare import (
    compare_images, difference_image, load_png, save_png,
)
from controller.render.poses import REFERENCE_POSES, standing_pose
from controller.render.scene import RenderSettings
from conftest import require

GOLDEN_DIR = Path(__file__).parent / "golden"
SIZE = (320, 240)
UPDATE = os.environ.get("VPIGEON_UPDATE_GOLDEN", "") == "1"


@pytest.fixture(scope="module")
def target():
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(),
            "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri")
    tgt = HeadlessTarget(SIZE, RenderSettings(photodiode_size_px=24, samples=4))
    tgt.set_camera(*orbit_camera((-20, 0, 105), 440, -35, 14, SIZE))
    yield tgt
    tgt.close()


def _render(target, pose) -> np.ndarray:
    target.draw(*pose, True)
    target.present()
    return target.read_pixels()


@pytest.mark.parametrize("name", sorted(REFERENCE_POSES))
def test_reference_pose_matches_golden(target, name, tmp_path):
    image = _render(target, REFERENCE_POSES[name]())
    path = GOLDEN_DIR / f"{name}.png"
    if UPDATE:
        save_png(path, image)
    result = compare_images(image, load_png(path))
    if not result.passed:
        save_png(tmp_path / f"{name}-actual.png", image)
        save_png(tmp_path / f"{name}-diff.png", difference_image(image, load_png(path)))
    assert result.passed, f"{name}: {result.reason} (actual and diff PNGs in {tmp_path})"


def test_compare_fails_when_the_head_moves_20mm(target):
    pos, rot = standing_pose()
    pos[1, 0] += 20.0
    result = compare_images(_render(target, (pos, rot)), load_png(GOLDEN_DIR / "standing.png"))
    assert not result.passed
    assert result.differing_fraction > 0.01


def test_compare_fails_when_a_colour_changes(target):
    golden = load_png(GOLDEN_DIR / "standing.png")
    recoloured = golden.copy()
    bird = np.any(np.abs(golden.astype(int) - golden[5, 5].astype(int)) > 8, axis=-1)
    recoloured[bird] = recoloured[bird] // 2
    assert not compare_images(recoloured, golden).passed


def test_compare_tolerates_render_noise_and_a_tiny_pose_change(target):
    golden = load_png(GOLDEN_DIR / "standing.png")
    noise = np.random.default_rng(0).integers(-4, 5, golden.shape)
    noisy = np.clip(golden.astype(int) + noise, 0, 255).astype(np.uint8)
    assert compare_images(noisy, golden).passed
    pos, rot = standing_pose()
    pos[1, 0] += 0.2
    assert compare_images(_render(target, (pos, rot)), golden).passed


def test_compare_rejects_a_different_size():
    a = np.zeros((4, 4, 3), np.uint8)
    assert not compare_images(a, np.zeros((4, 5, 3), np.uint8)).passed
