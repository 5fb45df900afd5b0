"""BVH import (the Blender sample, any channel order, malformed files) and export."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import SAMPLE_BVH, SAMPLE_BVH_SEGMENTS
from model_export import bvh
from model_export.io import load_any, parse_map
from vpigeon.errors import DataFormatError

MAP = "body=body,head=head,left_foot=left_foot,right_foot=right_foot"


def test_sample_imports_with_the_blender_segment_map():
    data = load_any(SAMPLE_BVH, segments=SAMPLE_BVH_SEGMENTS)
    assert data.n_frames == 3089 and data.fps == 24.0 and data.n_sequences == 1
    assert data.mask.all() and np.isfinite(data.frames).all()
    height = data.world_pos_mm[:, :, 2]
    # a standing human in metres -> mm, z up: pelvis ~0.7 m, face above it, ankles near the ground
    assert 600 < height[:, 0].mean() < 800
    assert np.all(height[:, 1] > height[:, 0] + 300)
    assert np.all(height[:, 2:] < 150) and np.all(height[:, 2:] > 0)
    left_y = data.frames[:, 13]  # left foot lateral offset in the body frame: on the left (+y)
    right_y = data.frames[:, 19]
    assert left_y.mean() > right_y.mean() + 50


def test_units_option_scales(tmp_path):
    metres = load_any(SAMPLE_BVH, segments=SAMPLE_BVH_SEGMENTS)
    cm = load_any(SAMPLE_BVH, segments=SAMPLE_BVH_SEGMENTS, bvh_units="cm")
    np.testing.assert_allclose(cm.world_pos_mm * 100, metres.world_pos_mm, rtol=1e-12, atol=1e-9)
    with pytest.raises(DataFormatError, match="unknown BVH units"):
        load_any(SAMPLE_BVH, segments=SAMPLE_BVH_SEGMENTS, bvh_units="furlong")


def _poses(T=30, seed=0):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 4, (T, 4, 3)), axis=0) + np.array([1000.0, -500.0, 100.0])
    rot = Rotation.from_rotvec(rng.normal(0, 0.6, (T * 4, 3))).as_matrix().reshape(T, 4, 3, 3)
    return pos, rot


@pytest.mark.parametrize("order", ["XYZ", "ZXY", "YZX", "ZYX"])
def test_any_channel_order_round_trips(tmp_path, order):
    pos, rot = _poses()
    bvh.write_bvh(tmp_path / "a.bvh", pos, rot, fps=120.0, rotation_order=order)
    text = (tmp_path / "a.bvh").read_text()
    assert f"Xposition Yposition Zposition {order[0]}rotation {order[1]}rotation {order[2]}rotation" in text
    data = load_any(tmp_path / "a.bvh", segments=MAP)
    assert data.fps == 120.0
    np.testing.assert_allclose(data.world_pos_mm, pos, atol=2e-3)
    np.testing.assert_allclose(data.world_rot, rot, atol=1e-6)


def test_deeper_skeleton_forward_kinematics(tmp_path):
    """A chain with offsets and a 3-channel joint: FK against a hand computation."""
    text = """HIERARCHY
ROOT hips
{
  OFFSET 0 1 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 0.5 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    JOINT head
    {
      OFFSET 0 0.25 0
      CHANNELS 3 Xrotation Yrotation Zrotation
      End Site
      {
        OFFSET 0 0.1 0
      }
    }
  }
  JOINT lfoot
  {
    OFFSET 0.1 -0.9 0
    CHANNELS 3 Xrotation Yrotation Zrotation
  }
  JOINT rfoot
  {
    OFFSET -0.1 -0.9 0
    CHANNELS 3 Xrotation Yrotation Zrotation
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
0.2 0 0 0 0 90 90 0 0 0 0 0 0 0 0 0 0 0
"""
    (tmp_path / "h.bvh").write_text(text)
    data = load_any(tmp_path / "h.bvh", segments="body=hips,head=head,left_foot=lfoot,right_foot=rfoot")
    assert data.fps == 30.0
    p = data.world_pos_mm
    # rest: BVH y up -> z; BVH x (left) -> y; BVH z (forward) -> x
    np.testing.assert_allclose(p[0, 0], [0, 0, 1000], atol=1e-9)
    np.testing.assert_allclose(p[0, 1], [0, 0, 1750], atol=1e-9)
    np.testing.assert_allclose(p[0, 2], [0, 100, 100], atol=1e-9)
    # frame 1: root moved +0.2 m along BVH x (vpigeon y), root yawed 90 deg about BVH y,
    # spine yawed another 90: the head is still straight above
    np.testing.assert_allclose(p[1, 0], [0, 200, 1000], atol=1e-9)
    np.testing.assert_allclose(p[1, 1], [0, 200, 1750], atol=1e-9)
    # root yaw 90 deg about the vertical: the left foot (BVH +x) swings to BVH -z, i.e. vpigeon -x
    np.testing.assert_allclose(p[1, 2], [-100, 200, 100], atol=1e-9)
    np.testing.assert_allclose(data.world_rot[1, 0], Rotation.from_euler("z", 90, degrees=True).as_matrix(), atol=1e-12)


GOOD = """HIERARCHY
ROOT body
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT head
  {
    OFFSET 0 0.1 0.1
    CHANNELS 3 Zrotation Xrotation Yrotation
  }
  JOINT left_foot
  {
    OFFSET 0.02 -0.1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
  }
  JOINT right_foot
  {
    OFFSET -0.02 -0.1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
  }
}
MOTION
Frames: 3
Frame Time: 0.0083333333
0 0.1 0 0 0 0 0 0 0 0 0 0 0 0 0
0 0.1 0.01 0 0 5 0 0 0 0 0 0 0 0 0
0 0.1 0.02 0 0 10 0 0 0 0 0 0 0 0 0
"""


def _write(tmp_path, text):
    path = tmp_path / "m.bvh"
    path.write_text(text)
    return path


def test_good_file_loads(tmp_path):
    data = load_any(_write(tmp_path, GOOD), segments=MAP)
    assert data.n_frames == 3 and data.fps == 120.0
    # 10 mm along BVH z (vpigeon x) per frame, seen from the previous frame's heading (5 deg yaw)
    np.testing.assert_allclose(data.frames[2, 0], 10.0 * np.cos(np.deg2rad(5.0)), atol=1e-9)
    np.testing.assert_allclose(data.frames[2, 3], np.deg2rad(5.0), atol=1e-12)


@pytest.mark.parametrize("mutate, words", [
    (lambda t: t[: t.index("MOTION")], "no MOTION section"),
    (lambda t: t[: t.index("JOINT right_foot")] + "\nMOTION\nFrames: 1\nFrame Time: 0.1\n0\n", "line 15: file ends inside the HIERARCHY"),
    (lambda t: t.rsplit("\n", 2)[0] + "\n", r"truncated: Frames says 3, the file has 2"),
    (lambda t: t.replace("Frames: 3", "Frames: 3\nFrame Time: oops").replace("Frame Time: 0.0083333333\n", ""), "Frame Time value"),
    (lambda t: t.replace("Frame Time: 0.0083333333", "Frame Time: 0"), "Frame Time must be positive"),
    (lambda t: t.replace("0 0.1 0.01 0 0 5 0 0 0 0 0 0 0 0 0", "0 0.1 0.01 0 0 5 0 0 0 0 0 0 0 0"), r"line 26 \(frame 1\): 14 values, the hierarchy has 15"),
    (lambda t: t.replace("0 0.1 0.01 0 0 5 0", "0 0.1 nan 0 0 5 0"), r"line 26 \(frame 1\): NaN"),
    (lambda t: t.replace("0 0.1 0.01 0 0 5 0", "0 0.1 abc 0 0 5 0"), r"line 26 \(frame 1\): non-numeric"),
    (lambda t: t.replace("CHANNELS 3 Zrotation Xrotation Yrotation\n  }\n  JOINT left", "CHANNELS 3 Zrotation Xrotation Wrotation\n  }\n  JOINT left"), "line 9: unknown channel 'Wrotation'"),
    (lambda t: t.replace("CHANNELS 3 Zrotation Xrotation Yrotation\n  }\n  JOINT left", "CHANNELS 9 Zrotation Xrotation Yrotation\n  }\n  JOINT left"), "line 9: bad channel count 9"),
    (lambda t: t.replace("OFFSET 0 0.1 0.1", "OFFSET 0 nan 0.1"), "line 8: value 'nan' is not finite"),
    (lambda t: t.replace("JOINT left_foot", "JOINT head"), "joint name 'head' appears twice"),
    (lambda t: t.replace("JOINT left_foot", "BONE left_foot"), "line 11: unexpected 'BONE'"),
])
def test_malformed_files_name_the_line(tmp_path, mutate, words):
    path = _write(tmp_path, mutate(GOOD))
    with pytest.raises(DataFormatError, match=words) as info:
        load_any(path, segments=MAP)
    assert "m.bvh" in str(info.value)


def test_unknown_joint_is_named(tmp_path):
    with pytest.raises(DataFormatError, match=r"unknown joint\(s\) head=Head; the file has body, head"):
        load_any(_write(tmp_path, GOOD), segments=MAP.replace("head=head", "head=Head"))


def test_segment_map_errors(tmp_path):
    path = _write(tmp_path, GOOD)
    with pytest.raises(DataFormatError, match="needs a segment map"):
        load_any(path)
    with pytest.raises(DataFormatError, match="no entry for segment"):
        parse_map("body=a,head=b", "--segments")
    with pytest.raises(DataFormatError, match="unknown segment 'tail'"):
        parse_map("body=a,head=b,left_foot=c,right_foot=d,tail=e", "--segments")
    with pytest.raises(DataFormatError, match="not of the form"):
        parse_map("body", "--segments")


def test_binary_garbage_is_a_clear_error(tmp_path):
    path = tmp_path / "g.bvh"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DataFormatError, match="g.bvh"):
        load_any(path, segments=MAP)


def test_absurd_values_are_named_not_propagated(tmp_path):
    path = _write(tmp_path, GOOD.replace("0 0.1 0.01 0 0 5 0", "0 1e300 0.01 0 0 5 0"))
    with pytest.raises(DataFormatError, match="frame 1: the body pose is not finite or more than 1000 km"):
        load_any(path, segments=MAP)


def test_random_corruption_gives_only_clear_errors(tmp_path):
    """Token-level mutations of a good file: it loads or raises DataFormatError, nothing else."""
    rng = np.random.default_rng(0)
    tokens = ["1e308", "nan", "{", "}", "JOINT", "End", "OFFSET", "CHANNELS", "3", "7", "MOTION", "\n", "x", "Xrotation"]
    for _ in range(150):
        parts = GOOD.split(" ")
        for _ in range(int(rng.integers(1, 4))):
            j = int(rng.integers(len(parts)))
            parts[j] = tokens[int(rng.integers(len(tokens)))]
        path = _write(tmp_path, " ".join(parts))
        try:
            load_any(path, segments=MAP)
        except DataFormatError as exc:
            assert "m.bvh" in str(exc)
