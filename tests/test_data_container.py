"""The .npz mocap container and z-score normalisation."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from model_export import container, normalize
from model_export.container import MocapData
from vpigeon.errors import DataFormatError


def _data(T=50, S=2, **over):
    rng = np.random.default_rng(0)
    fields = dict(frames=rng.normal(size=(T, 24)), mask=rng.random((T, 24)) > 0.1, fps=120.0,
                  sequence_starts=np.array([0, T // 2][:S], np.int64), start_poses=rng.normal(size=(S, 3)),
                  source="test", phase=rng.integers(-1, 2, T).astype(np.int8))
    fields.update(over)
    return MocapData(**fields)


def _raw(path):
    with np.load(path) as npz:
        return {k: npz[k] for k in npz.files}


def test_save_load_round_trip(tmp_path):
    data = _data(world_pos_mm=np.zeros((50, 4, 3)), world_rot=np.tile(np.eye(3), (50, 4, 1, 1)))
    container.save(tmp_path / "a.npz", data)
    back = container.load(tmp_path / "a.npz")
    for name in ("frames", "mask", "sequence_starts", "start_poses", "phase", "world_pos_mm", "world_rot"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.fps == 120.0 and back.source == "test"
    assert back.segments == ("body", "head", "left_foot", "right_foot")
    assert back.sequence_bounds() == [(0, 25), (25, 50)]
    assert back.missing_fraction() == pytest.approx(1 - data.mask.mean())
    raw = _raw(tmp_path / "a.npz")
    assert str(raw["format"]) == "vpigeon-mocap" and int(raw["version"]) == 1


@pytest.mark.parametrize("key, value, words", [
    ("frames", np.zeros((50, 23)), "'frames' has shape"),
    ("mask", np.zeros((49, 24), bool), "'mask' has shape"),
    ("mask", np.zeros((50, 24)), "'mask' must be an array of kind"),
    ("sequence_starts", np.array([1, 10]), "sequence_starts"),
    ("sequence_starts", np.array([0, 10, 5]), "sequence_starts"),
    ("start_poses", np.zeros((3, 3)), "'start_poses' has shape"),
    ("fps", np.array(-1.0), "'fps' must be a positive"),
    ("format", np.array("something-else"), "'format' is"),
    ("version", np.array(7), "'version' is 7"),
    ("phase", np.full(50, 5, np.int8), "'phase' must hold only"),
])
def test_malformed_keys_are_named(tmp_path, key, value, words):
    container.save(tmp_path / "a.npz", _data())
    raw = _raw(tmp_path / "a.npz")
    raw[key] = value
    np.savez(tmp_path / "b.npz", **raw)
    with pytest.raises(DataFormatError, match=words) as info:
        container.load(tmp_path / "b.npz")
    assert "b.npz" in str(info.value)


def test_nan_frame_is_named(tmp_path):
    container.save(tmp_path / "a.npz", _data())
    raw = _raw(tmp_path / "a.npz")
    raw["frames"][17, 3] = np.nan
    np.savez(tmp_path / "b.npz", **raw)
    with pytest.raises(DataFormatError, match="not finite at frame 17"):
        container.load(tmp_path / "b.npz")


def test_missing_key_and_truncated_file(tmp_path):
    container.save(tmp_path / "a.npz", _data())
    raw = _raw(tmp_path / "a.npz")
    del raw["mask"]
    np.savez(tmp_path / "b.npz", **raw)
    with pytest.raises(DataFormatError, match="missing key"):
        container.load(tmp_path / "b.npz")
    blob = (tmp_path / "a.npz").read_bytes()
    (tmp_path / "c.npz").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(DataFormatError, match="c.npz"):
        container.load(tmp_path / "c.npz")
    with pytest.raises(DataFormatError, match="no such file"):
        container.load(tmp_path / "nope.npz")


def test_constructor_validates():
    with pytest.raises(DataFormatError, match="no frames"):
        _data(T=0, S=1, sequence_starts=np.array([0]), start_poses=np.zeros((1, 3)))
    with pytest.raises(DataFormatError, match="must come together"):
        _data(world_pos_mm=np.zeros((50, 4, 3)))


def test_constant_dim_does_not_divide_by_zero():
    frames = np.random.default_rng(1).normal(size=(100, 24))
    frames[:, 5] = 3.0
    mean, std = normalize.fit(frames)
    assert std[5] == 1.0 and mean[5] == 3.0
    z = normalize.apply(frames, mean, std)
    assert np.all(np.isfinite(z)) and np.all(z[:, 5] == 0.0)
    np.testing.assert_allclose(z[:, :5].std(axis=0), 1.0)


def test_fit_ignores_missing_values():
    frames = np.zeros((10, 2))
    frames[:, 0] = np.arange(10)
    frames[5:, 0] = 1e6  # missing, must not count
    mask = np.ones((10, 2), bool)
    mask[5:, 0] = False
    mean, std = normalize.fit(frames, mask)
    assert mean[0] == pytest.approx(2.0)
    assert std[0] == pytest.approx(np.std(np.arange(5)))


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 30), st.just(24)), elements=st.floats(-1e4, 1e4)))
def test_apply_invert_round_trip(frames):
    mean, std = normalize.fit(frames)
    assert np.all(std >= normalize.MIN_STD)
    out = np.empty_like(frames)
    z = normalize.apply(frames, mean, std, out=out)
    assert z is out
    np.testing.assert_allclose(normalize.invert(z, mean, std), frames, atol=1e-7, rtol=1e-9)
