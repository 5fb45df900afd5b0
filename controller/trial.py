"""A small runtime reader of recorded trials for playback mode.

Reads the mocap container (``.npz``, docs/ARCHITECTURE.md) with numpy only:
the controller must not import ``model_export``. BVH and C3D recordings are
converted once, offline, with ``vpigeon convert`` (their importers need the
segment/marker maps and the training code's dependencies, which the rig does
not load). Playback plays the frames of one sequence; missing dims
(``mask == False``, typically occluded feet) are filled in online.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from vpigeon.errors import DataFormatError


@dataclasses.dataclass(frozen=True)
class Trial:
    """A playback trial.

    Attributes
    ----------
    frames : ndarray (T, 24) float32
        Representation frames, un-normalised (mm / rad); 0 where missing.
    known : ndarray (T, 24) bool
        True where observed.
    fps : float
    source : str
    """

    frames: np.ndarray
    known: np.ndarray
    fps: float
    source: str


def load_trial(path: str | Path, sequence: int = 0) -> Trial:
    """Load one sequence of a container file for playback."""
    path = Path(path)
    if path.suffix.lower() in (".bvh", ".c3d"):
        raise DataFormatError(f"{path}: playback reads .npz containers only",
                              hint=f"convert it first: vpigeon convert {path} --out trial.npz")
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != "vpigeon-mocap":
                raise DataFormatError(f"{path}: key 'format' is {str(z['format'])!r}, "
                                      "not 'vpigeon-mocap'")
            frames, mask = z["frames"], z["mask"]
            fps = float(z["fps"])
            starts = z["sequence_starts"] if "sequence_starts" in z else np.array([0])
    except (OSError, ValueError, KeyError) as exc:
        raise DataFormatError(f"{path}: not a readable mocap container ({exc})") from None
    if frames.ndim != 2 or frames.shape[1] != 24 or mask.shape != frames.shape:
        raise DataFormatError(f"{path}: frames/mask must be (T, 24), got {frames.shape}/{mask.shape}")
    if not 0 <= sequence < len(starts):
        raise DataFormatError(f"{path}: no sequence {sequence} (it has {len(starts)})")
    stop = starts[sequence + 1] if sequence + 1 < len(starts) else len(frames)
    sl = slice(int(starts[sequence]), int(stop))
    known = mask[sl].astype(bool) & np.isfinite(frames[sl])
    data = np.where(known, frames[sl], 0.0).astype(np.float32)
    if len(data) < 2:
        raise DataFormatError(f"{path}: sequence {sequence} has {len(data)} frames; need >= 2")
    return Trial(frames=data, known=known, fps=fps, source=str(path))
