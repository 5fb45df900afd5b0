"""Importers on hostile input: deep skeletons, big files, size guard, scale warnings, maps."""

import logging
import tracemalloc

import numpy as np
import pytest

from model_export import bvh, io, synth
from vpigeon import cli
from vpigeon.errors import DataFormatError

MAP = {"body": "j0", "head": "j1", "left_foot": "j2", "right_foot": "j3"}


def _chain_bvh(path, n_joints, n_frames, seed=0, offset_m=0.01):
    """A BVH whose joints are nested one inside the next (a chain ``n_joints`` deep)."""
    rng = np.random.default_rng(seed)
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0",
             "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for j in range(1, n_joints):
        lines += [f"JOINT j{j}", "{", f"OFFSET 0 {offset_m} 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 0 0", "}"] + ["}"] * n_joints
    lines += ["MOTION", f"Frames: {n_frames}", "Frame Time: 0.0083333333"]
    values = rng.uniform(-5, 5, (n_frames, 6 + 3 * (n_joints - 1)))
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
        np.savetxt(f, values, fmt="%.6f")
    return path


def test_a_5000_joint_deep_hierarchy_parses_without_recursion(tmp_path):
    path = _chain_bvh(tmp_path / "deep.bvh", 5000, 3)
    header = bvh.read_header(path)
    assert len(header.joints) == 5000 and header.joints[-1].parent == 4998
    data = bvh.load_bvh(path, {**MAP, "right_foot": "j4999"}, units="m")
    assert data.n_frames == 3 and np.isfinite(data.frames).all()


def test_motion_table_is_parsed_without_per_line_copies(tmp_path):
    """Peak traced memory of an import stays a small multiple of the file size.

    On this file the line-list parser this replaced peaked at 6.8x the file
    size (8.3x, 497 MB, for a 60 MB file); the streaming one at 1.6x.
    """
    path = _chain_bvh(tmp_path / "big.bvh", 40, 5000, offset_m=0.02)
    size = path.stat().st_size
    tracemalloc.start()
    try:
        data = bvh.load_bvh(path, {**MAP, "right_foot": "j39"})
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert data.n_frames == 5000
    assert peak < 3.5 * size, (peak, size)


def test_files_over_the_size_limit_are_refused_before_reading(tmp_path, monkeypatch):
    path = _chain_bvh(tmp_path / "m.bvh", 4, 50)
    monkeypatch.setattr(bvh, "MAX_BVH_BYTES", path.stat().st_size - 1)
    with pytest.raises(DataFormatError, match="reads at most") as info:
        bvh.load_bvh(path, MAP)
    assert "split the take" in info.value.hint


def test_implausible_scale_warns(tmp_path, caplog):
    path = _chain_bvh(tmp_path / "cm.bvh", 4, 30, offset_m=3.0)           # 3 m between joints
    with caplog.at_level(logging.WARNING, logger="model_export.io"):
        io.load_any(path, segments="body=j0,head=j1,left_foot=j2,right_foot=j3")
    assert any("body-to-foot distance" in r.getMessage() and "--bvh-units" in r.getMessage()
               for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="model_export.io"):
        io.load_any(path, segments="body=j0,head=j1,left_foot=j2,right_foot=j3", bvh_units="cm")
    assert not caplog.records                                          # 30 mm: plausible


def test_tiny_scale_warns(tmp_path, caplog):
    path = _chain_bvh(tmp_path / "mm.bvh", 4, 30, offset_m=0.001)
    with caplog.at_level(logging.WARNING, logger="model_export.io"):
        io.load_any(path, segments="body=j0,head=j1,left_foot=j2,right_foot=j3", bvh_units="mm")
    assert any("outside 5 mm to 2000 mm" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("text", [
    "body=B1,B2,B3;head=H1,H2,H3;left_foot=L1,L2,L3;right_foot=R1,R2,R3",
    "body=B1+B2+B3,head=H1+H2+H3,left_foot=L1+L2+L3,right_foot=R1+R2+R3",
    " body = B1, B2 ,B3 ; head=H1,H2,H3;left_foot=L1,L2,L3;right_foot=R1,R2,R3; ",
])
def test_marker_map_forms(text):
    assert io.parse_map(text, "--markers") == {"body": "B1+B2+B3", "head": "H1+H2+H3",
                                               "left_foot": "L1+L2+L3", "right_foot": "R1+R2+R3"}


def test_segment_map_forms():
    expected = {"body": "Hips", "head": "Head", "left_foot": "LF", "right_foot": "RF"}
    assert io.parse_map("body=Hips,head=Head,left_foot=LF,right_foot=RF", "--segments") == expected
    assert io.parse_map("body=Hips;head=Head;left_foot=LF;right_foot=RF", "--segments") == expected


def test_wrong_names_are_named_with_the_available_ones(tmp_path, capsys):
    path = _chain_bvh(tmp_path / "w.bvh", 4, 5)
    assert cli.main(["convert", str(path), "--segments", "body=j0,head=Head,left_foot=j2,right_foot=j3",
                     "--out", str(tmp_path / "o.npz")]) == 2
    err = capsys.readouterr().err
    assert "unknown joint(s) head=Head" in err and "j0, j1, j2, j3" in err
    assert "vpigeon info" in err and "check the file is complete" not in err
    result = synth.synthesize(240, seed=3)
    c3d = tmp_path / "s.c3d"
    synth.write_exports(result, c3d_path=c3d)
    labels = synth.marker_labels(synth.load_params())
    text = ("body=body_1,body_2,body_3;head=head_1,head_2,nose;"
            "left_foot=left_foot_1,left_foot_2,left_foot_3;right_foot=right_foot_1,right_foot_2,right_foot_3")
    assert cli.main(["convert", str(c3d), "--markers", text, "--out", str(tmp_path / "c.npz")]) == 2
    err = capsys.readouterr().err
    assert "['nose'] for segment 'head'" in err and ", ".join(labels) in err
    assert "vpigeon info" in err and "check the file is complete" not in err
    ok = text.replace("nose", "head_3")
    assert cli.main(["convert", str(c3d), "--markers", ok, "--out", str(tmp_path / "sub" / "c.npz")]) == 0


def test_info_without_a_map_lists_joints_and_markers(tmp_path, capsys):
    path = _chain_bvh(tmp_path / "i.bvh", 3, 12)
    assert cli.main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "joints:    3" in out and "  j0 (6 channels)" in out and "      j2 (3 channels)" in out
    assert "frames:    12" in out and "fps:       120" in out
    c3d = tmp_path / "s.c3d"
    synth.write_exports(synth.synthesize(120, seed=1), c3d_path=c3d)
    assert cli.main(["info", str(c3d)]) == 0
    out = capsys.readouterr().out
    assert "markers:   16" in out and "  right_foot_4" in out and "frames:    120" in out
