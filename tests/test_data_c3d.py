"""C3D import: rigid fit, occlusion mask, malformed files; synth export round trip."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from controller.kinematics import rotmat_to_expmap
from model_export import synth
from model_export.c3d_io import rigid_fit, write_c3d
from model_export.io import load_any
from vpigeon.errors import DataFormatError

PARAMS = dataclasses.replace(synth.load_params(), sequences_min_seconds=2.0, sequences_max_seconds=5.0)
MAP = synth.marker_map(PARAMS)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("c3d")
    result = synth.synthesize(2400, seed=7, params=PARAMS)
    synth.write_exports(result, folder / "s.c3d", folder / "s.bvh")
    return result, folder


def _rotation_error_rad(a, b):
    return np.linalg.norm(rotmat_to_expmap(np.swapaxes(a, -1, -2) @ b), axis=-1)


def test_synth_c3d_and_bvh_reimport_to_the_same_poses(exported):
    result, folder = exported
    data = result.data
    assert data.n_sequences > 1
    c3d_data = load_any(folder / "s.c3d", markers=MAP)
    bvh_data = load_any(folder / "s.bvh", segments="body=body,head=head,left_foot=left_foot,right_foot=right_foot")
    for other in (c3d_data, bvh_data):
        assert other.n_frames == data.n_frames and other.fps == 120.0
        assert np.abs(other.world_pos_mm - data.world_pos_mm).max() < 0.1
        assert _rotation_error_rad(other.world_rot, data.world_rot).max() < 1e-3
    np.testing.assert_array_equal(c3d_data.sequence_starts, data.sequence_starts)
    np.testing.assert_array_equal(c3d_data.mask, data.mask)
    assert not c3d_data.mask.all()  # the foot gaps survive as missing data


def test_c3d_occlusion_becomes_mask(exported):
    result, _ = exported
    labels = result.labels
    foot = [i for i, name in enumerate(labels) if name.startswith("left_foot")]
    gap = ~result.valid[:, foot].any(axis=1)
    assert gap.any()
    assert not result.data.mask[gap][:, 12:18].any()
    assert result.data.mask[gap][:, :6].all()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), hidden=st.integers(-1, 3))
def test_rigid_fit_recovers_a_known_pose(seed, hidden):
    rng = np.random.default_rng(seed)
    layout = np.array([[0, 0, 0], [30, 0, 0], [5, 20, 0], [-10, 3, 25.0]]) + rng.normal(0, 2, (4, 3))
    rot = Rotation.random(5, random_state=seed).as_matrix()
    pos = rng.normal(0, 1000, (5, 3))
    markers = pos[:, None] + np.einsum("tij,mj->tmi", rot, layout)
    valid = np.ones((5, 4), bool)
    if hidden >= 0:
        valid[:, hidden] = False
        markers[:, hidden] = 1e9  # an occluded marker's coordinates must not matter
    fit_pos, fit_rot, fitted = rigid_fit(layout, markers, valid)
    assert fitted.all()
    np.testing.assert_allclose(fit_pos, pos, atol=1e-6)
    np.testing.assert_allclose(fit_rot, rot, atol=1e-9)


def test_rigid_fit_refuses_too_few_or_collinear_markers():
    layout = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [20, 0, 0.0]])
    markers = np.repeat(layout[None], 2, axis=0)
    valid = np.array([[True, True, False, False], [True, True, False, True]])
    _, rot, fitted = rigid_fit(layout, markers, valid)
    assert not fitted.any()
    np.testing.assert_array_equal(rot, np.repeat(np.eye(3)[None], 2, axis=0))


def _small_c3d(tmp_path, name="m.c3d", **over):
    result = synth.synthesize(400, seed=3, params=PARAMS)
    args = dict(markers_mm=result.markers_mm.copy(), valid=result.valid.copy(), labels=list(result.labels))
    args.update(over)
    path = tmp_path / name
    write_c3d(path, args["markers_mm"], args["valid"], args["labels"], 120.0, np.array([0]))
    return path, result


def test_truncated_c3d(tmp_path):
    path, _ = _small_c3d(tmp_path)
    blob = path.read_bytes()
    path.write_bytes(blob[: int(len(blob) * 0.6)])
    with pytest.raises(DataFormatError, match=r"m.c3d: truncated: the header promises 400 frames"):
        load_any(path, markers=MAP)


def test_garbage_c3d(tmp_path):
    path = tmp_path / "g.c3d"
    path.write_bytes(b"not a c3d file at all" * 10)
    with pytest.raises(DataFormatError, match="g.c3d"):
        load_any(path, markers=MAP)


def test_unknown_marker_and_too_few_markers(tmp_path):
    path, _ = _small_c3d(tmp_path)
    with pytest.raises(DataFormatError, match=r"unknown marker\(s\) \['beak'\] for segment 'head'"):
        load_any(path, markers=MAP.replace("head_1", "beak"))
    with pytest.raises(DataFormatError, match="segment 'body' has 2 marker"):
        load_any(path, markers=MAP.replace("body_1+body_2+body_3+body_4", "body_1+body_2"))
    with pytest.raises(DataFormatError, match="needs a marker map"):
        load_any(path)


def test_nan_on_a_valid_marker_is_named(tmp_path):
    result = synth.synthesize(400, seed=3, params=PARAMS)
    markers = result.markers_mm.copy()
    markers[123, 5] = np.nan
    valid = result.valid.copy()
    valid[123, 5] = True
    path, _ = _small_c3d(tmp_path, markers_mm=markers, valid=valid)
    with pytest.raises(DataFormatError, match=r"frame 123: marker 'head_2' has NaN"):
        load_any(path, markers=MAP)


def test_wrong_label_count(tmp_path):
    result = synth.synthesize(400, seed=3, params=PARAMS)
    path, _ = _small_c3d(tmp_path, labels=list(result.labels[:-2]))
    with pytest.raises(DataFormatError, match=r"POINT:LABELS has 14 names for 16 points"):
        load_any(path, markers=MAP)


def test_segment_never_seen(tmp_path):
    result = synth.synthesize(400, seed=3, params=PARAMS)
    valid = result.valid.copy()
    valid[:, 12:16] = False
    path, _ = _small_c3d(tmp_path, valid=valid)
    with pytest.raises(DataFormatError, match="'right_foot': its first three markers are never seen"):
        load_any(path, markers=MAP)


def test_random_corruption_gives_only_clear_errors(tmp_path):
    """Byte flips in the header/parameters: the file loads or raises DataFormatError, nothing else."""
    path, _ = _small_c3d(tmp_path)
    blob = path.read_bytes()
    rng = np.random.default_rng(0)
    errors = 0
    for _ in range(30):
        data = bytearray(blob)
        for _ in range(5):
            data[int(rng.integers(0, 3000))] = int(rng.integers(0, 256))
        path.write_bytes(bytes(data))
        try:
            load_any(path, markers=MAP)
        except DataFormatError as exc:
            assert "m.c3d" in str(exc)
            errors += 1
    assert errors > 0
