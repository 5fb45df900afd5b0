"""The calibration applied to the rig's own headless render target: life-size pigeon, LUT in the shader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calibration.calfile import geometry_section, load_for_display, update_section
from calibration.gamma_csv import fit_measurements, read_measurements
from calibration.geometry import DisplayGeometry, pixels_per_mm, project_to_pixels
from conftest import require_egl

EXAMPLE_CSV = Path(__file__).resolve().parents[1] / "docs" / "example-gamma.csv"
RES = (640, 360)
GEOM = DisplayGeometry((480.0, 270.0), RES, 300.0, eye_offset_mm=(20.0, -10.0), screen_center_mm=(0.0, 0.0, 90.0))


@pytest.fixture
def rig_calibration(tmp_path):
    path = tmp_path / "cal.json"
    update_section(path, "geometry", geometry_section(GEOM), "headless", RES)
    gamma = fit_measurements(read_measurements(EXAMPLE_CSV))
    update_section(path, "gamma", gamma.to_dict(), "headless", RES)
    return load_for_display(path, "headless", RES, require=("geometry", "gamma"))


def _render_bird(cal, pose):
    from controller.render.headless import HeadlessTarget
    from controller.render.scene import RenderSettings

    settings = RenderSettings(background_rgb=(0.0, 0.0, 0.0), photodiode_size_px=0, samples=0)
    with HeadlessTarget(RES, settings) as target:
        target.set_camera(cal.view, cal.proj)
        target.set_gamma_lut(cal.gamma_lut)
        target.draw(*pose, photodiode_on=False)
        target.present()
        return target.read_pixels()


def _skinned_vertices_mm(pose) -> np.ndarray:
    """World positions of every mesh vertex, skinned on the CPU as the vertex shader does."""
    from controller.render.pigeon_model import build_pigeon_mesh
    from controller.render.skeleton import PigeonSkeleton

    mesh = build_pigeon_mesh()
    bones = PigeonSkeleton().update(*pose).astype(float)  # (B, 4, 4), stored transposed (GL layout)
    homog = np.c_[mesh.positions_mm, np.ones(len(mesh.positions_mm))]
    return np.einsum("nj,njk->nk", homog, bones[mesh.bone.astype(int)])[:, :3]


@pytest.mark.parametrize("depth_mm", [0.0, 250.0])
def test_the_rig_renders_the_pigeon_where_the_calibrated_projection_says(rig_calibration, depth_mm):
    """Silhouette box of the rendered bird = box of its skinned vertices projected by project_to_pixels."""
    require_egl()
    from controller.render.poses import standing_pose

    pose = standing_pose((depth_mm, 0.0), heading_deg=90.0)  # side-on, walking across the screen
    image = _render_bird(rig_calibration, pose)
    rows, cols = np.nonzero(image.max(axis=2) > 0)
    assert rows.size > 500
    px = project_to_pixels(_skinned_vertices_mm(pose), rig_calibration.view, rig_calibration.proj, RES)
    np.testing.assert_allclose([cols.min(), cols.max() + 1], [px[:, 0].min(), px[:, 0].max()], atol=2.0)
    np.testing.assert_allclose([rows.min(), rows.max() + 1], [px[:, 1].min(), px[:, 1].max()], atol=2.0)


def test_a_pigeon_at_the_screen_plane_is_life_size_and_shrinks_behind_it(rig_calibration):
    require_egl()
    from controller.render.poses import standing_pose

    pose0 = standing_pose((0.0, 0.0), heading_deg=90.0)
    verts = _skinned_vertices_mm(pose0)
    length_mm = np.ptp(verts[:, 1])
    width_px = [np.ptp(np.nonzero(_render_bird(rig_calibration, standing_pose((x, 0.0), 90.0)).max(axis=2))[1]) + 1
                for x in (0.0, 300.0)]
    # at the glass: mm on the screen = mm of the bird (to within its own depth, ±~10 %)
    assert width_px[0] / pixels_per_mm(GEOM)[0] == pytest.approx(length_mm, rel=0.1)
    # 300 mm behind the glass, seen from 300 mm: half the size (similar triangles, same depth caveat)
    assert width_px[1] / width_px[0] == pytest.approx(0.5, rel=0.1)


def test_the_rig_background_goes_through_the_calibrated_lut(rig_calibration):
    """A mid-grey request shows the drive level the fitted display needs for half its luminance range."""
    require_egl()
    from controller.render.headless import HeadlessTarget
    from controller.render.scene import RenderSettings

    settings = RenderSettings(background_rgb=(0.5, 0.5, 0.5), photodiode_size_px=0, samples=0)
    with HeadlessTarget(RES, settings) as target:
        target.set_gamma_lut(rig_calibration.gamma_lut)
        target.draw_blank(False)
        target.present()
        drive = target.read_pixels()[RES[1] // 2, RES[0] // 2, 1] / 255.0
    gamma = fit_measurements(read_measurements(EXAMPLE_CSV))
    lmin, lmax = gamma.lmin_lmax_cd_m2()
    shown = (gamma.predict_gray_cd_m2(drive) - lmin) / (lmax - lmin)
    assert shown == pytest.approx(0.5, abs=0.01)
    assert drive == pytest.approx(0.5 ** (1 / 2.3), abs=0.02)  # ~0.74, not 0.5: the LUT is applied
