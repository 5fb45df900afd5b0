"""Cheaper geometry, same picture: pattern-preserving rings, hidden-triangle removal, vertex compaction."""

from __future__ import annotations

import numpy as np
import pytest

from controller.render import scene as scene_module
from controller.render.camera import orbit_camera
from controller.render.headless import HeadlessTarget, egl_available
from controller.render.mesh import (
    Ellipsoid, drop_hidden, drop_unused_vertices, ellipsoid, pattern_rings, solid,
)
from controller.render.pigeon_model import PigeonColours, _wing_colour, build_pigeon_mesh
from controller.render.poses import REFERENCE_POSES
from controller.render.scene import RenderSettings
from conftest import require


def _stripes(p, n):
    """Dark bands across x in (10, 19) and x < -40, like the wing bars."""
    rgb = np.full((len(p), 3), 0.6)
    rgb[((p[:, 0] > 10) & (p[:, 0] < 19)) | (p[:, 0] < -40)] = 0.1
    return rgb


@pytest.mark.parametrize("paint", [_stripes, _wing_colour(PigeonColours(), (0, 0, 0), np.eye(3))])
def test_pattern_rings_keep_every_colour_change_of_the_fine_grid(paint):
    radii = (86.0, 13.0, 31.0)
    fine = ellipsoid((0, 0, 0), radii, paint, bone=0, n_lat=64, n_lon=32)
    theta = pattern_rings((0, 0, 0), radii, paint, n_lat=64, n_lon=32, shape_step=4)
    grid = np.linspace(0.0, np.pi, 65)
    kept = np.isin(grid, theta)
    assert kept[::4].all() and len(theta) < 40
    rings = fine.colours.reshape(65, 32, 3)
    last = 0
    for i in np.nonzero(kept)[0][1:]:     # across dropped rings the fine colour is constant
        if i > last + 1:
            assert np.all(rings[last:i + 1] == rings[last]), f"rings {last}..{i} change colour"
        last = i
    coarse = ellipsoid((0, 0, 0), radii, paint, bone=0, n_lon=32, theta=theta)
    np.testing.assert_array_equal(coarse.colours.reshape(len(theta), 32, 3), rings[kept])


def test_drop_hidden_removes_only_triangles_inside_another_solid():
    big = Ellipsoid((0, 0, 0), (50.0, 40.0, 30.0))
    small = Ellipsoid((10, 0, 0), (10.0, 10.0, 10.0))
    outer = ellipsoid(big.centre_mm, big.radii_mm, solid((1, 0, 0)), bone=0)
    inner = ellipsoid(small.centre_mm, small.radii_mm, solid((0, 1, 0)), bone=0)
    kept_outer, kept_inner = drop_hidden([(outer, big), (inner, small)])
    assert len(kept_outer.triangles) == len(outer.triangles)     # nothing of it is inside
    assert len(kept_inner.triangles) == 0                        # wholly inside the big one
    other_bone = ellipsoid((0, 0, 0), (5.0, 5.0, 5.0), solid((0, 0, 1)), bone=1)
    with pytest.raises(ValueError, match="one rigid bone"):
        drop_hidden([(outer, big), (other_bone, None)])


def test_drop_unused_vertices_keeps_the_triangles():
    mesh = build_pigeon_mesh(drop_hidden_triangles=False)
    mesh.triangles = mesh.triangles[: len(mesh.triangles) // 2]
    compact = drop_unused_vertices(mesh)
    assert len(compact.positions_mm) < len(mesh.positions_mm)
    np.testing.assert_array_equal(compact.positions_mm[compact.triangles],
                                  mesh.positions_mm[mesh.triangles])
    np.testing.assert_array_equal(compact.colours[compact.triangles], mesh.colours[mesh.triangles])


def _views(target: HeadlessTarget, size) -> list[np.ndarray]:
    images = []
    for azimuth in range(-180, 180, 45):
        for elevation in (0, 35):
            target.set_camera(*orbit_camera((0, 0, 100), 520, azimuth, elevation, size))
            for pose in (REFERENCE_POSES["standing"](), REFERENCE_POSES["head_turned"]()):
                target.draw(*pose, False)
                target.present()
                images.append(target.read_pixels())
    return images


def test_dropping_hidden_triangles_leaves_the_picture_unchanged(monkeypatch):
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(),
            "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri")
    size = (240, 160)
    images = {}
    for drop in (False, True):
        monkeypatch.setattr(scene_module, "build_pigeon_mesh",
                            lambda dims, colours, drop=drop: build_pigeon_mesh(dims, colours, drop))
        with HeadlessTarget(size, RenderSettings(samples=0)) as target:
            images[drop] = _views(target, size)
            triangles = target.scene.triangle_count
        images[f"{drop}-triangles"] = triangles
    assert images["True-triangles"] < 0.9 * images["False-triangles"]
    for k, (all_triangles, fewer) in enumerate(zip(images[False], images[True])):
        assert np.array_equal(all_triangles, fewer), \
            f"view {k}: {np.count_nonzero(np.any(all_triangles != fewer, -1))} pixels differ"
