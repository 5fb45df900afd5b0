"""Headless render target: Protocol, photodiode patch, gamma LUT, camera, allocation-free draw."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from controller.interfaces import RenderTarget
from controller.render.camera import orbit_camera
from controller.render.headless import HeadlessTarget, egl_available
from controller.render.poses import standing_pose
from controller.render.scene import RenderSettings, map_through_lut, patch_viewport
from conftest import require
from vpigeon.errors import RenderError

SIZE = (160, 120)
EGL_INSTALL = "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri"


class _FakeClock:
    def __init__(self):
        self.t = 1_000

    def now_ns(self) -> int:
        self.t += 7
        return self.t


@pytest.fixture(scope="module")
def target():
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(), EGL_INSTALL)
    settings = RenderSettings(photodiode_corner="top-left", photodiode_size_px=16, samples=0)
    tgt = HeadlessTarget(SIZE, settings, clock=_FakeClock())
    tgt.set_camera(*orbit_camera((0, 0, 100), 450, -90, 5, SIZE))
    yield tgt
    tgt.close()


def _background_level(target) -> np.ndarray:
    return np.round(np.asarray(target.scene._clear_rgb) * 255).astype(int)


def test_headless_target_implements_the_protocol(target):
    assert isinstance(target, RenderTarget)
    assert target.size_px == SIZE


def test_present_returns_the_clock_time_after_finish(target):
    target.draw(*standing_pose(), False)
    first = target.present()
    second = target.present()
    assert second == first + 7


def test_photodiode_patch_alternates_white_black_at_the_corner(target):
    for on, level in ((True, 255), (False, 0), (True, 255)):
        target.draw(*standing_pose(), on)
        target.present()
        img = target.read_pixels()
        assert img.shape == (SIZE[1], SIZE[0], 3) and img.dtype == np.uint8
        assert np.all(img[:16, :16] == level)
        assert not np.all(img[16:32, :16] == level)   # the patch is exactly 16 px


def test_patch_viewport_corners():
    assert patch_viewport((100, 80), "bottom-left", 10) == (0, 0, 10, 10)
    assert patch_viewport((100, 80), "top-right", 10) == (90, 70, 10, 10)
    with pytest.raises(RenderError, match="middle"):
        patch_viewport((100, 80), "middle", 10)


def test_bird_is_drawn_and_blank_is_background_only(target):
    target.draw(*standing_pose(), False)
    bird = target.read_pixels()
    background = _background_level(target)
    covered = np.any(np.abs(bird.astype(int) - background) > 3, axis=-1)
    assert 0.03 < covered.mean() < 0.6
    target.draw_blank(False)
    blank = target.read_pixels()
    assert np.all(np.abs(blank[16:].astype(int) - background) <= 1)


def test_gamma_lut_is_applied_to_bird_and_background_but_not_to_the_patch(target):
    target.draw(*standing_pose(), True)
    plain = target.read_pixels().astype(int)
    try:
        target.set_gamma_lut(np.linspace(1.0, 0.0, 17, dtype=np.float32))  # inverting LUT
        target.draw(*standing_pose(), True)
        inverted = target.read_pixels().astype(int)
    finally:
        target.set_gamma_lut(np.linspace(0.0, 1.0, 256, dtype=np.float32))
    assert np.all(inverted[:16, :16] == 255)                       # patch not mapped
    body = np.ones(plain.shape[:2], bool)
    body[:16, :16] = False
    assert np.abs(inverted[body] - (255 - plain[body])).max() <= 2


def test_constant_lut_flattens_the_image(target):
    try:
        target.set_gamma_lut(np.full(8, 0.2, np.float32))
        target.draw(*standing_pose(), False)
        img = target.read_pixels().astype(int)
    finally:
        target.set_gamma_lut(np.linspace(0.0, 1.0, 256, dtype=np.float32))
    assert np.all(np.abs(img[16:] - 51) <= 1)


def test_background_is_mapped_through_the_lut_like_numpy_interp():
    table = np.column_stack([np.linspace(0, 1, 5) ** 2] * 3)
    assert np.allclose(map_through_lut((0.5, 0.25, 1.0), table),
                       np.interp([0.5, 0.25, 1.0], np.linspace(0, 1, 5), table[:, 0]))


@pytest.mark.parametrize("lut", [np.zeros(1), np.array([0.0, 1.5]), np.zeros((4, 2)),
                                 np.array([0.0, np.nan])])
def test_bad_lut_is_refused(target, lut):
    with pytest.raises(RenderError):
        target.set_gamma_lut(lut)


def test_bad_shapes_are_refused(target):
    pos, rot = standing_pose()
    with pytest.raises(RenderError, match="expected"):
        target.draw(pos[:3], rot, False)
    with pytest.raises(RenderError, match="camera"):
        target.set_camera(np.eye(3), np.eye(4))


def test_camera_moves_the_bird(target):
    target.draw(*standing_pose(), False)
    left = target.read_pixels()
    target.set_camera(*orbit_camera((150, 0, 100), 450, -90, 5, SIZE))
    try:
        target.draw(*standing_pose(), False)
        shifted = target.read_pixels()
    finally:
        target.set_camera(*orbit_camera((0, 0, 100), 450, -90, 5, SIZE))
    background = _background_level(target)
    cols = lambda img: np.nonzero(np.any(np.abs(img.astype(int) - background) > 3, -1)[20:].any(0))[0]
    assert cols(shifted).mean() < cols(left).mean() - 20     # camera moved +x: bird moves left on screen


def test_draw_is_allocation_free_in_steady_state(target):
    pos, rot = standing_pose()
    for _ in range(20):
        target.draw(pos, rot, True)
        target.present()
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        for k in range(300):
            target.draw(pos, rot, k % 2 == 0)
            target.present()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 4096, f"{grown} bytes retained over 300 frames"


def test_invalid_size_is_refused():
    with pytest.raises(RenderError, match="not positive"):
        HeadlessTarget((0, 10))


def test_per_channel_and_long_luts(target):
    ramp = np.linspace(0.0, 1.0, 4096, dtype=np.float32)
    table = np.column_stack([np.zeros_like(ramp), ramp, np.ones_like(ramp)])   # (4096, 3) > capacity
    try:
        target.set_gamma_lut(table)
        target.draw(*standing_pose(), False)
        bird = target.read_pixels().astype(int)
        target.draw_blank(False)
        img = target.read_pixels().astype(int)
    finally:
        target.set_gamma_lut(np.linspace(0.0, 1.0, 256, dtype=np.float32))
    green = round(target.scene.background_rgb[1] * 255)
    assert np.all(img[16:, :, 0] == 0) and np.all(img[16:, :, 2] == 255)
    assert np.all(np.abs(img[16:, :, 1] - green) <= 1)
    assert np.all(bird[16:, :, 0] == 0) and np.all(bird[16:, :, 2] == 255)   # shader too
    assert np.abs(bird[16:, :, 1] - green).max() > 30                         # the bird is there
