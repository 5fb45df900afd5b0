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
import math
import zipfile
import zlib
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
    """Load one sequence of a container file for playback.

    Raises
    ------
    DataFormatError
        Naming the file and what is wrong: not an ``.npz``, unreadable or
        truncated (e.g. half copied), not a ``vpigeon-mocap`` container, a
        key of the wrong shape or type (``fps`` must be one finite number > 0,
        ``frames``/``mask`` ``(T, 24)``), no such sequence, fewer than 2 frames.
    """
    path = Path(path)
    if path.suffix.lower() in (".bvh", ".c3d"):
        raise DataFormatError(f"{path}: playback reads .npz containers only",
                              hint=f"convert it first: vpigeon convert {path} --out trial.npz")
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise DataFormatError(f"{path}: a single .npy array, not a mocap container (.npz)")
        with z:
            if "format" not in z or str(z["format"]) != "vpigeon-mocap":
                raise DataFormatError(f"{path}: key 'format' is "
                                      f"{str(z['format']) if 'format' in z else None!r}, not 'vpigeon-mocap'")
            frames, mask, fps = z["frames"], z["mask"], z["fps"]
            starts = z["sequence_starts"] if "sequence_starts" in z else np.array([0])
    except DataFormatError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise DataFormatError(f"{path}: not a readable mocap container ({type(exc).__name__}: {exc})",
                              hint="the file is missing, truncated (still being copied?) or not a "
                                   "container; re-copy it or re-make it with `vpigeon convert`") from None
    fps = _fps(path, fps)
    frames, mask = _frames(path, frames, mask)
    sl = _sequence(path, starts, sequence, len(frames))
    known = mask[sl].astype(bool) & np.isfinite(frames[sl])
    data = np.where(known, frames[sl], 0.0).astype(np.float32)
    if len(data) < 2:
        raise DataFormatError(f"{path}: sequence {sequence} has {len(data)} frames; need >= 2")
    return Trial(frames=data, known=known, fps=fps, source=str(path))


def _fps(path: Path, fps: np.ndarray) -> float:
    if fps.size != 1 or not np.issubdtype(fps.dtype, np.number) or np.iscomplexobj(fps):
        raise DataFormatError(f"{path}: key 'fps' must be one number, got a {fps.dtype} array "
                              f"of shape {fps.shape}")
    value = float(fps.reshape(()))
    if not (math.isfinite(value) and 0 < value <= 10_000):
        raise DataFormatError(f"{path}: key 'fps' is {value!r}; it must be finite and in (0, 10000]")
    return value


def _frames(path: Path, frames: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``frames (T, 24)`` float and ``mask (T, 24)`` bool, checked."""
    if frames.ndim != 2 or frames.shape[1] != 24 or mask.shape != frames.shape:
        raise DataFormatError(f"{path}: frames/mask must be (T, 24), got {frames.shape}/{mask.shape}")
    if not (np.issubdtype(frames.dtype, np.floating) or np.issubdtype(frames.dtype, np.integer)):
        raise DataFormatError(f"{path}: key 'frames' must hold numbers, got dtype {frames.dtype}")
    if not (mask.dtype == bool or np.issubdtype(mask.dtype, np.integer)):
        raise DataFormatError(f"{path}: key 'mask' must be boolean, got dtype {mask.dtype}")
    return frames, mask


def _sequence(path: Path, starts: np.ndarray, sequence: int, n_frames: int) -> slice:
    """The frames of ``sequence``; ``starts (S,)`` must be increasing ints from 0 within the frames."""
    if (starts.ndim != 1 or not np.issubdtype(starts.dtype, np.integer) or len(starts) == 0
            or starts[0] != 0 or np.any(np.diff(starts) <= 0) or starts[-1] >= max(n_frames, 1)):
        raise DataFormatError(f"{path}: key 'sequence_starts' must be increasing frame indices "
                              f"from 0 below {n_frames}, got {starts.tolist()[:10]}")
    if not 0 <= sequence < len(starts):
        raise DataFormatError(f"{path}: no sequence {sequence} (it has {len(starts)})")
    stop = starts[sequence + 1] if sequence + 1 < len(starts) else n_frames
    return slice(int(starts[sequence]), int(stop))
