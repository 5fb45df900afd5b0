"""Head-tracked perspective: the off-axis camera follows the tracked eye (Kooima), slot by slot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration.geometry import (DisplayGeometry, eye_position_mm, off_axis_camera, project_to_pixels,
                                  screen_axes, screen_corners_mm)
from controller.records import TCOL_EYE, TCOL_STATE, TrackState
from controller.tracking.head_camera import HeadCamera
from helpers.loop import RingTarget
from helpers.tracking import make_closedloop_rig

GEOM = DisplayGeometry(screen_size_mm=(520.0, 290.0), resolution_px=(1280, 720), viewing_distance_mm=400.0,
                       screen_center_mm=(0.0, 0.0, 200.0))


def _pose(eye_xyz, heading=0.0):
    return np.array([*eye_xyz, math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)])


def test_the_camera_is_the_calibrated_kooima_camera_from_the_tracked_eye():
    cam = HeadCamera.from_geometry(GEOM)
    view0, proj0 = off_axis_camera(screen_corners_mm(GEOM), eye_position_mm(GEOM), GEOM.near_mm, GEOM.far_mm)
    assert np.allclose(cam.view, view0, atol=1e-4) and np.allclose(cam.proj, proj0, rtol=1e-5, atol=1e-6)
    eye_out = np.zeros(3)
    for eye in ([-300.0, 50.0, 180.0], [-450.0, -120.0, 260.0]):
        cam.update(True, _pose(eye), eye_out)
        view, proj = off_axis_camera(screen_corners_mm(GEOM), np.array(eye), GEOM.near_mm, GEOM.far_mm)
        assert np.allclose(cam.view, view, atol=1e-4) and np.allclose(cam.proj, proj, rtol=1e-5, atol=1e-6)
        assert eye_out.tolist() == eye


def test_the_eye_offset_turns_with_the_tracked_head():
    cam = HeadCamera.from_geometry(GEOM, eye_offset_mm=(20.0, 10.0, 5.0))
    eye = np.zeros(3)
    cam.update(True, _pose([-400.0, 0.0, 200.0], heading=math.pi / 2), eye)  # facing +y: forward is +y
    assert np.allclose(eye, [-400.0 - 10.0, 20.0, 205.0])


def test_a_virtual_bird_stays_put_in_the_room_as_the_eye_moves():
    """Its pixel is where the ray from the eye through it crosses the glass, for every eye."""
    cam = HeadCamera.from_geometry(GEOM)
    bird = np.array([150.0, 40.0, 120.0])  # behind the glass (x > 0)
    right, up, normal = screen_axes(GEOM)
    center = np.asarray(GEOM.screen_center_mm)
    pixels = []
    for eye in ([-400.0, 0.0, 200.0], [-380.0, 90.0, 230.0], [-300.0, -110.0, 170.0]):
        cam.update(True, _pose(eye), np.zeros(3))
        e = np.array(eye)
        s = ((center - e) @ normal) / ((bird - e) @ normal)
        hit = e + s * (bird - e) - center  # on the glass, from its centre
        expect = [(hit @ right / GEOM.screen_size_mm[0] + 0.5) * 1280, (0.5 - hit @ up / GEOM.screen_size_mm[1]) * 720]
        got = project_to_pixels(bird, cam.view, cam.proj, GEOM.resolution_px)
        assert np.allclose(got, expect, atol=0.05), (got, expect)
        pixels.append(got)
    assert np.ptp(np.array(pixels)[:, 0]) > 20  # the picture really changes with the eye (parallax)


def test_an_untracked_or_impossible_eye_falls_back_to_the_calibrated_one():
    cam = HeadCamera.from_geometry(GEOM)
    static = eye_position_mm(GEOM)
    eye = np.zeros(3)
    cam.update(True, _pose([100.0, 0.0, 200.0]), eye)  # behind the screen plane
    assert np.allclose(eye, static)
    cam.update(False, _pose([-300.0, 0.0, 200.0]), eye)
    assert np.allclose(eye, static)


class CameraTarget(RingTarget):
    """A ring target that records the camera each slot was drawn with."""

    def __init__(self, clock):
        super().__init__(clock)
        self.camera = None
        self.drawn_with = {}

    def set_camera(self, view, proj):
        self.camera = (view.copy(), proj.copy())

    def render_slot(self, slot, pos_mm, rot, blank):
        super().render_slot(slot, pos_mm, rot, blank)
        self.drawn_with[slot] = self.camera


def test_the_loop_draws_each_closed_loop_slot_with_its_own_eye():
    url = "sim://circle?radius_mm=150&center_mm=-400,0&period_s=2&rate_hz=250"  # a head moving about
    table = {"tracking": {"head_perspective": True}}
    loop, runs, target, device, clock, content, buffer = make_closedloop_rig(url=url, table=table)
    cam_target = CameraTarget(clock)
    loop.target = cam_target
    content.engine_factory = _with_camera(content.engine_factory)
    loop.submit("start", {"seconds": 0.5, "mode": "closedloop"})
    loop.run()
    run = runs[0]
    n = run.ring.written
    ti, tf = run.ring.track_int[:n], run.ring.track_float[:n]
    reference = HeadCamera.from_geometry(GEOM)
    eyes = set()
    for k in range(1, n):
        assert ti[k, TCOL_STATE] == TrackState.TRACKING
        reference.update(True, tf[k, :7], np.zeros(3))
        view, proj = cam_target.drawn_with[k]
        assert view.tobytes() == reference.view.tobytes() and proj.tobytes() == reference.proj.tobytes()
        eyes.add(tuple(tf[k, TCOL_EYE]))
    assert len(eyes) > 50 and run.dropped == 0


def _with_camera(engine_factory):
    def make():
        engine = engine_factory()
        engine.camera = HeadCamera.from_geometry(GEOM)
        return engine
    return make


def test_head_perspective_without_a_geometry_is_refused():
    from controller import config
    from controller.parts import head_camera_factory
    from vpigeon.errors import CalibrationError
    cfg = config.from_dict({"tracking": {"url": "sim://circle", "head_perspective": True}})
    with pytest.raises(CalibrationError, match="geometry section"):
        head_camera_factory(cfg)
    assert head_camera_factory(config.from_dict({"tracking": {"url": "sim://circle"}})) is None
