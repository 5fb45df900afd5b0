"""Off-axis display geometry: life-size on the glass, by projection and by rendering."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.geometry import (
    DisplayGeometry, camera_matrices, eye_position_mm, pixels_per_mm, project_to_pixels,
    screen_plane_to_world_mm,
)
from vpigeon.errors import CalibrationError

from conftest import require_egl  # noqa: E402

GEOM = DisplayGeometry(screen_size_mm=(527.0, 296.5), resolution_px=(1920, 1080), viewing_distance_mm=350.0,
                       eye_offset_mm=(60.0, -45.0), screen_center_mm=(0.0, 0.0, 160.0))


geometries = st.builds(
    DisplayGeometry,
    screen_size_mm=st.tuples(st.floats(100, 1500), st.floats(80, 900)),
    resolution_px=st.tuples(st.integers(320, 3840), st.integers(240, 2160)),
    viewing_distance_mm=st.floats(50, 3000),
    eye_offset_mm=st.tuples(st.floats(-500, 500), st.floats(-500, 500)),
    screen_center_mm=st.tuples(st.floats(-1000, 1000), st.floats(-1000, 1000), st.floats(0, 1000)),
    screen_yaw_rad=st.floats(-np.pi, np.pi),
)


@settings(max_examples=60, deadline=None)
@given(geom=geometries, uv=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)))
def test_points_on_the_glass_land_on_their_pixels_wherever_the_eye_is(geom, uv):
    """A point u, v (fraction of the screen from its centre) is drawn at the same pixel for any eye."""
    xy_mm = np.array(uv) * np.array(geom.screen_size_mm)
    view, proj = camera_matrices(geom)
    px = project_to_pixels(screen_plane_to_world_mm(geom, xy_mm), view, proj, geom.resolution_px)
    width, height = geom.resolution_px
    expected = np.array([(0.5 + uv[0]) * width, (0.5 - uv[1]) * height])
    np.testing.assert_allclose(px, expected, atol=2e-3 * max(width, height))


def test_a_100_mm_object_at_the_screen_plane_spans_100_mm_of_pixels():
    view, proj = camera_matrices(GEOM)
    ends = screen_plane_to_world_mm(GEOM, np.array([[-30.0, 20.0], [70.0, 20.0], [-30.0, -80.0]]))
    px = project_to_pixels(ends, view, proj, GEOM.resolution_px)
    ppm = pixels_per_mm(GEOM)
    assert px[1, 0] - px[0, 0] == pytest.approx(100.0 * ppm[0], rel=1e-4)
    assert px[2, 1] - px[0, 1] == pytest.approx(100.0 * ppm[1], rel=1e-4)  # rows grow downwards


def test_an_object_behind_the_glass_shrinks_by_similar_triangles():
    """A 100 mm bar 350 mm behind the glass, seen from 350 mm, covers 50 mm of the screen."""
    geom = DisplayGeometry((527.0, 296.5), (1920, 1080), 350.0, eye_offset_mm=(0.0, 0.0),
                           screen_center_mm=(0.0, 0.0, 160.0))
    eye = eye_position_mm(geom)
    view, proj = camera_matrices(geom)
    bar = np.array([[350.0, 50.0, 160.0], [350.0, -50.0, 160.0]])  # world +x is behind the screen
    px = project_to_pixels(bar, view, proj, geom.resolution_px)
    assert eye[0] == pytest.approx(-350.0)
    assert px[1, 0] - px[0, 0] == pytest.approx(50.0 * pixels_per_mm(geom)[0], rel=1e-4)


def test_view_matrix_is_rigid_and_puts_the_eye_at_the_origin():
    view, proj = camera_matrices(GEOM)
    assert view.dtype == np.float32 and proj.dtype == np.float32 and view.shape == proj.shape == (4, 4)
    rot = view[:3, :3].astype(float)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-6)
    eye = np.r_[eye_position_mm(GEOM), 1.0]
    np.testing.assert_allclose(view.astype(float) @ eye, [0, 0, 0, 1], atol=1e-3)
    centre = np.r_[GEOM.screen_center_mm, 1.0]
    np.testing.assert_allclose(view.astype(float) @ centre, [-60.0, 45.0, -350.0, 1.0], atol=1e-3)


def test_depth_between_near_and_far_maps_inside_clip_space():
    view, proj = camera_matrices(GEOM)
    eye = eye_position_mm(GEOM)
    for dist, inside in ((GEOM.near_mm * 1.01, True), (5000.0, True), (GEOM.near_mm * 0.5, False)):
        clip = proj.astype(float) @ view.astype(float) @ np.r_[eye + [dist, 0, 0], 1.0]
        assert (abs(clip[2] / clip[3]) <= 1.0) == inside, dist


@pytest.mark.parametrize("kwargs", [
    {"screen_size_mm": (0.0, 300.0)}, {"resolution_px": (1920, -1)}, {"viewing_distance_mm": -5.0},
    {"near_mm": 100.0, "far_mm": 50.0}, {"eye_offset_mm": (float("nan"), 0.0)},
])
def test_bad_geometry_is_refused_naming_the_key(kwargs):
    base = dict(screen_size_mm=(500.0, 300.0), resolution_px=(1920, 1080), viewing_distance_mm=300.0)
    with pytest.raises(CalibrationError) as err:
        DisplayGeometry(**{**base, **kwargs})
    assert "geometry" in str(err.value)


def test_geometry_dict_round_trip_and_missing_key():
    assert DisplayGeometry.from_dict(GEOM.to_dict()) == GEOM
    broken = GEOM.to_dict()
    del broken["viewing_distance_mm"]
    with pytest.raises(CalibrationError, match="viewing_distance_mm"):
        DisplayGeometry.from_dict(broken)


@pytest.mark.parametrize("geom", [
    GEOM,
    DisplayGeometry((400.0, 300.0), (800, 640), 200.0, eye_offset_mm=(-120.0, 80.0), screen_yaw_rad=0.7),
])
def test_rendered_100_mm_bars_measure_100_mm_of_pixels(geom):
    """Rasterised through the camera, the pattern's bars span 100 mm × px/mm (±1 px), both axes."""
    require_egl()
    from calibration.display import BAR_LENGTH_MM, measure_bar_px, render_test_pattern

    image = render_test_pattern(geom)
    assert image.shape == (geom.resolution_px[1], geom.resolution_px[0], 3)
    horizontal, vertical = measure_bar_px(image, geom)
    ppm = pixels_per_mm(geom)
    assert abs(horizontal - BAR_LENGTH_MM * ppm[0]) <= 1.0
    assert abs(vertical - BAR_LENGTH_MM * ppm[1]) <= 1.0


def test_rendered_grid_lines_fall_where_the_projection_says():
    """Every 50 mm grid line is lit in the column the projection predicts."""
    require_egl()
    from calibration.display import render_test_pattern

    image = render_test_pattern(GEOM)
    view, proj = camera_matrices(GEOM)
    xs = np.arange(-250.0, 251.0, 50.0)
    cols = project_to_pixels(screen_plane_to_world_mm(GEOM, np.stack([xs, np.full_like(xs, 120.0)], 1)),
                             view, proj, GEOM.resolution_px)
    row = image[int(cols[0, 1])]  # a row far from the bars
    lit = np.flatnonzero(row[:, 1] > 0)
    for x_px in cols[:, 0]:
        assert np.min(np.abs(lit + 0.5 - x_px)) <= 1.0, x_px
