"""vpigeon synth / convert / info through the real dispatcher."""

import numpy as np

from conftest import SAMPLE_BVH, SAMPLE_BVH_SEGMENTS
from model_export import container, synth
from vpigeon import cli


def test_synth_convert_info(tmp_path, capsys):
    out, c3d, bvh = tmp_path / "s.npz", tmp_path / "s.c3d", tmp_path / "s.bvh"
    assert cli.main(["synth", "--frames", "900", "--seed", "4", "--out", str(out), "--c3d", str(c3d), "--bvh", str(bvh)]) == 0
    assert "900 frames" in capsys.readouterr().out
    data = container.load(out)
    assert data.n_frames == 900 and data.phase is not None and data.source == "synth:seed=4,frames=900"
    converted = tmp_path / "c.npz"
    assert cli.main(["convert", str(c3d), "--markers", synth.marker_map(synth.load_params()), "--out", str(converted)]) == 0
    again = container.load(converted)
    assert np.abs(again.world_pos_mm - data.world_pos_mm).max() < 0.1
    assert cli.main(["convert", str(bvh), "--segments", "body=body,head=head,left_foot=left_foot,right_foot=right_foot",
                     "--fps", "60", "--out", str(tmp_path / "b.npz")]) == 0
    assert container.load(tmp_path / "b.npz").fps == 60.0
    capsys.readouterr()
    assert cli.main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    for words in ("frames:    900", "fps:       120", "segments:  body, head, left_foot, right_foot",
                  "missing:", "sequences: 1", "phase:     labelled"):
        assert words in text, words


def test_convert_the_sample_bvh(tmp_path, capsys):
    out = tmp_path / "h.npz"
    assert cli.main(["convert", str(SAMPLE_BVH), "--segments", SAMPLE_BVH_SEGMENTS, "--out", str(out)]) == 0
    assert "3089 frames at 24 fps" in capsys.readouterr().out
    assert cli.main(["info", str(SAMPLE_BVH), "--segments", SAMPLE_BVH_SEGMENTS]) == 0
    assert "frames:    3089" in capsys.readouterr().out


def test_errors_exit_2_with_file_and_hint(tmp_path, capsys):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT a\n{\n")
    assert cli.main(["convert", str(bad), "--segments", "body=a,head=a,left_foot=a,right_foot=a", "--out", str(tmp_path / "o.npz")]) == 2
    err = capsys.readouterr().err
    assert "bad.bvh" in err and "hint:" in err and "Traceback" not in err
    assert cli.main(["info", str(tmp_path / "missing.npz")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert cli.main(["synth", "--frames", "10", "--out", str(tmp_path / "x.txt")]) == 2
    assert ".npz" in capsys.readouterr().err
