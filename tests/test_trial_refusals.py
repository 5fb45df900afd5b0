"""The playback trial reader refuses a damaged or malformed container with a DataFormatError naming it."""

from __future__ import annotations

import numpy as np
import pytest

from controller.trial import load_trial
from vpigeon.errors import DataFormatError


def _fields(**over):
    fields = dict(format=np.array("vpigeon-mocap"), version=np.array(1), frames=np.zeros((10, 24)),
                  mask=np.ones((10, 24), bool), fps=np.array(120.0), sequence_starts=np.array([0]))
    fields.update(over)
    return fields


@pytest.mark.parametrize("over, phrase", [
    ({"fps": np.array([120.0, 60.0])}, "'fps' must be one number"),
    ({"fps": np.array("fast")}, "'fps' must be one number"),
    ({"fps": np.array(np.nan)}, "'fps' is nan"),
    ({"fps": np.array(0.0)}, "'fps' is 0.0"),
    ({"frames": np.full((10, 24), "x")}, "'frames' must hold numbers"),
    ({"mask": np.full((10, 24), 0.5)}, "'mask' must be boolean"),
    ({"frames": np.zeros((10, 23)), "mask": np.ones((10, 23), bool)}, "(T, 24)"),
    ({"sequence_starts": np.array([0, 20])}, "sequence_starts"),
    ({"sequence_starts": np.array([0.0])}, "sequence_starts"),
    ({"sequence_starts": np.array([3, 1])}, "sequence_starts"),
])
def test_malformed_keys_are_refused(tmp_path, over, phrase):
    path = tmp_path / "t.npz"
    np.savez(path, **_fields(**over))
    with pytest.raises(DataFormatError, match="t.npz") as err:
        load_trial(path)
    assert phrase in str(err.value), str(err.value)


def test_damaged_files_are_refused(tmp_path):
    good = tmp_path / "good.npz"
    np.savez(good, **_fields())
    assert load_trial(good).frames.shape == (10, 24)
    for cut in (10, good.stat().st_size // 2, good.stat().st_size - 30):
        half = tmp_path / f"half{cut}.npz"
        half.write_bytes(good.read_bytes()[:cut])  # a copy still in progress
        with pytest.raises(DataFormatError, match=half.name) as err:
            load_trial(half)
        assert "truncated" in err.value.hint
    single = tmp_path / "one.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(DataFormatError, match="one.npy"):
        load_trial(single)
    with pytest.raises(DataFormatError, match="missing.npz"):
        load_trial(tmp_path / "missing.npz")
