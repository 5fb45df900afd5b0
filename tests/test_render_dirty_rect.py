"""Partial redraw (dirty rectangle) is pixel for pixel the full redraw; the bird bounds are conservative."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from controller.render.camera import orbit_camera
from controller.render.dirty_rect import BirdScreenBounds, DirtyRect, bone_box_corners
from controller.render.headless import HeadlessTarget, egl_available
from controller.render.pigeon_model import BONE_COUNT, build_pigeon_mesh
from controller.render.poses import LocalPart, compose_pose, standing_pose
from controller.render.scene import RenderSettings
from controller.render.skeleton import PigeonSkeleton
from conftest import require

SIZE = (320, 180)
MESH = build_pigeon_mesh()


def _walk(frames: int):
    """Poses of a bird walking +x across the view, turning and bobbing its head."""
    for k in range(frames):
        bob = 12.0 * np.sin(2 * np.pi * k / 11.0)
        yield k, compose_pose((-330.0 + 11.0 * k, 20.0 * np.sin(k / 9.0)), 4.0 * k,
                              head=LocalPart((70.0 + bob, 0.0, 84.0), 10.0 * np.sin(k / 5.0), 4.0))


def _frame(target: HeadlessTarget, k: int, pose) -> np.ndarray:
    """Draw frame ``k`` (every 7th blank) on ``target``'s own context and read it back."""
    with target.ctx:          # two targets in one process: make this one's context current
        if k % 7 == 6:
            target.draw_blank(k % 2 == 0)
        else:
            target.draw(*pose, k % 2 == 0)
        target.present()
        return target.read_pixels()


def _changes(target: HeadlessTarget, k: int) -> None:
    """Mid-walk changes that must force a full redraw: camera, gamma LUT."""
    with target.ctx:
        if k == 25:
            target.set_camera(*orbit_camera((0, 0, 100), 700, -80, 10, SIZE))
        if k == 40:
            target.set_gamma_lut(np.linspace(0.0, 1.0, 64, dtype=np.float32) ** 0.7)


@pytest.fixture(params=[0, 4], ids=["no-msaa", "msaa4"])
def targets(request):
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(),
            "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri")
    partial = HeadlessTarget(SIZE, RenderSettings(samples=request.param, photodiode_size_px=20))
    full = HeadlessTarget(SIZE, RenderSettings(samples=request.param, photodiode_size_px=20,
                                               dirty_rect=False))
    yield partial, full
    for target in (full, partial):
        target.ctx.__enter__()    # current for the release (no __exit__: the context is gone)
        target.close()


def test_partial_redraw_matches_full_redraw_over_a_walk(targets):
    partial, full = targets
    areas = []
    for k, pose in _walk(60):
        for target in targets:
            _changes(target, k)
        got, expected = _frame(partial, k, pose), _frame(full, k, pose)
        assert np.array_equal(got, expected), \
            f"frame {k}: {np.count_nonzero(np.any(got != expected, -1))} pixels differ"
        redrawn = partial.scene.last_redraw_px
        if k in (0, 25, 40):
            assert redrawn is None            # first frame and after camera / LUT changes
        else:
            assert redrawn is not None
            areas.append(redrawn[2] * redrawn[3])
        assert full.scene.last_redraw_px is None
    assert np.median(areas) < 0.5 * SIZE[0] * SIZE[1]   # it really redrew only a part


def test_the_comparison_catches_a_too_small_rectangle(targets, monkeypatch):
    partial, full = targets
    monkeypatch.setattr(partial.scene._dirty.bounds, "_pad", -12.0)   # cut into the bird
    differing = 0
    for k, pose in _walk(12):
        differing += not np.array_equal(_frame(partial, k, pose), _frame(full, k, pose))
    assert differing > 0


def _projected_vertices(bones: np.ndarray, view, proj) -> np.ndarray:
    """Window pixels (N, 2) and clip w (N,) of every mesh vertex, skinned like the shader."""
    M = np.transpose(bones.astype(float), (0, 2, 1))[MESH.bone.astype(int)]
    world = np.einsum("nij,nj->ni", M[:, :3, :3], MESH.positions_mm) + M[:, :3, 3]
    clip = np.c_[world, np.ones(len(world))] @ (proj.astype(float) @ view.astype(float)).T
    return (clip[:, :2] / clip[:, 3:] + 1.0) * 0.5 * np.array(SIZE), clip[:, 3]


cameras = st.builds(lambda x, d, az, el: orbit_camera((x, 0.0, 100.0), d, az, el, SIZE),
                    st.floats(-300, 300), st.floats(300, 1500), st.floats(-180, 180),
                    st.floats(-10, 60))
poses = st.builds(lambda x, y, heading, hx, hyaw, lift: compose_pose(
    (x, y), heading, head=LocalPart((hx, 0.0, 84.0), hyaw, 0.0),
    right_foot=LocalPart((30.0, -22.0, lift), 0.0, 20.0)),
    st.floats(-400, 400), st.floats(-200, 200), st.floats(-180, 180), st.floats(30, 110),
    st.floats(-80, 80), st.floats(0, 30))


@settings(max_examples=80, deadline=None)
@given(poses, cameras)
def test_bounds_hold_every_vertex_on_screen(pose, camera):
    view, proj = camera
    bones = PigeonSkeleton().update(*pose)
    bounds = BirdScreenBounds(bone_box_corners(MESH.positions_mm, MESH.bone, BONE_COUNT), SIZE)
    bounds.set_camera(view, proj)
    px, w = _projected_vertices(bones, view, proj)
    if not bounds.update(bones):
        return                                   # a box corner is behind the eye: full redraw
    assert np.all(w > 0)                         # (a vertex behind the eye puts a corner there)
    x0, y0, x1, y1 = bounds.rect
    on_screen = (px[:, 0] >= 0) & (px[:, 0] <= SIZE[0]) & (px[:, 1] >= 0) & (px[:, 1] <= SIZE[1])
    inside = px[on_screen]
    assert np.all((inside[:, 0] >= x0) & (inside[:, 0] <= x1))
    assert np.all((inside[:, 1] >= y0) & (inside[:, 1] <= y1))
    assert 0 <= x0 <= x1 <= SIZE[0] and 0 <= y0 <= y1 <= SIZE[1]


def _dirty() -> tuple[DirtyRect, np.ndarray]:
    bounds = BirdScreenBounds(bone_box_corners(MESH.positions_mm, MESH.bone, BONE_COUNT), SIZE)
    bounds.set_camera(*orbit_camera((0, 0, 100), 1200, -90, 5, SIZE))
    return DirtyRect(bounds, SIZE), PigeonSkeleton().update(*standing_pose())


def test_first_frame_other_framebuffer_and_invalidate_redraw_everything():
    dirty, bones = _dirty()
    fbo_a, fbo_b = object(), object()
    assert dirty.for_bird(fbo_a, bones) is None                   # first frame
    box = dirty.for_bird(fbo_a, bones)
    assert box is not None and 0 < box[2] * box[3] < SIZE[0] * SIZE[1]
    assert dirty.for_bird(fbo_b, bones) is None                   # another framebuffer
    dirty.invalidate()
    assert dirty.for_bird(fbo_b, bones) is None
    assert dirty.for_blank(fbo_b) == box                          # clears where the bird was
    assert dirty.for_blank(fbo_b)[2:] == (0, 0)                   # then nothing is left


def test_union_of_last_and_this_frame():
    dirty, bones = _dirty()
    fbo = object()
    dirty.for_bird(fbo, bones)
    here = dirty.for_bird(fbo, bones)
    moved = PigeonSkeleton().update(*standing_pose((150.0, 0.0)))
    both = dirty.for_bird(fbo, moved)
    there = dirty.for_bird(fbo, moved)
    assert both[0] == here[0] and both[0] + both[2] == there[0] + there[2]
    assert both[2] > here[2] and both[2] > there[2]


def test_a_bird_behind_the_camera_means_a_full_redraw():
    dirty, _ = _dirty()
    fbo = object()
    dirty.for_bird(fbo, PigeonSkeleton().update(*standing_pose()))
    behind = PigeonSkeleton().update(*standing_pose((0.0, -1300.0)))   # camera at y = -1200
    assert dirty.for_bird(fbo, behind) is None
    nan = PigeonSkeleton().update(*standing_pose((np.nan, 0.0)))
    assert dirty.for_bird(fbo, nan) is None


def test_a_box_over_the_area_limit_means_a_full_redraw():
    bounds = BirdScreenBounds(bone_box_corners(MESH.positions_mm, MESH.bone, BONE_COUNT), SIZE)
    bounds.set_camera(*orbit_camera((0, 0, 100), 600, -90, 5, SIZE))
    bones = PigeonSkeleton().update(*standing_pose())
    fbo = object()
    for fraction, partial in ((1.0, True), (0.01, False)):
        dirty = DirtyRect(bounds, SIZE, full_redraw_fraction=fraction)
        dirty.for_bird(fbo, bones)
        assert (dirty.for_bird(fbo, bones) is not None) == partial
