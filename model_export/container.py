"""The project's mocap container: one ``.npz`` file, documented in docs/data.md.

Keys (docs/ARCHITECTURE.md): ``format`` ("vpigeon-mocap"), ``version`` (1),
``frames (T, 24)``, ``mask (T, 24)``, ``fps``, ``segments (4,)``,
``sequence_starts (S,)``, ``start_poses (S, 3)``, optional ``world_pos_mm
(T, 4, 3)``, ``world_rot (T, 4, 3, 3)``, ``phase (T,)``, and ``source``.

``frames`` is finite everywhere. Where ``mask`` is False the value was not
observed: importers fill it by interpolating the segment pose across the gap
(see docs/data.md), and learners must not treat it as data.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from controller.kinematics import N_DOF, N_SEGMENTS, SEGMENTS, StartPose
from vpigeon.errors import DataFormatError

FORMAT = "vpigeon-mocap"
VERSION = 1
_REQUIRED = ("format", "version", "frames", "mask", "fps", "segments", "sequence_starts", "start_poses", "source")
_OPTIONAL = ("world_pos_mm", "world_rot", "phase")


@dataclass(frozen=True)
class MocapData:
    """A mocap recording in the 24-dof representation, with its sequences.

    Attributes
    ----------
    frames : ndarray of shape (T, 24), float64
        Representation frames (not normalised), mm and rad.
    mask : ndarray of shape (T, 24), bool
        True where observed, False where missing.
    fps : float
        Frames per second.
    sequence_starts : ndarray of shape (S,), int64
        First frame of each sequence; starts with 0, strictly increasing.
    start_poses : ndarray of shape (S, 3), float64
        Per sequence: x_mm, y_mm, heading_rad of the body at its first frame.
    source : str
        Where the data came from (a path or ``synth:seed=..``).
    segments : tuple of str
        Always ``("body", "head", "left_foot", "right_foot")``.
    world_pos_mm : ndarray of shape (T, 4, 3) or None
        World segment positions, mm.
    world_rot : ndarray of shape (T, 4, 3, 3) or None
        World segment rotations.
    phase : ndarray of shape (T,), int8, or None
        Ground truth: 0 hold, 1 thrust, -1 unknown.
    """

    frames: np.ndarray
    mask: np.ndarray
    fps: float
    sequence_starts: np.ndarray
    start_poses: np.ndarray
    source: str
    segments: tuple = SEGMENTS
    world_pos_mm: np.ndarray | None = None
    world_rot: np.ndarray | None = None
    phase: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        validate(self, self.source or "<MocapData>")

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.frames.shape[0])

    @property
    def n_sequences(self) -> int:
        """Number of sequences S."""
        return int(self.sequence_starts.shape[0])

    def sequence_bounds(self) -> list[tuple[int, int]]:
        """Return ``[(start, stop), ...]`` frame index ranges, one per sequence."""
        stops = list(self.sequence_starts[1:]) + [self.n_frames]
        return [(int(a), int(b)) for a, b in zip(self.sequence_starts, stops)]

    def start_pose(self, index: int) -> StartPose:
        """The :class:`StartPose` of sequence ``index``."""
        return StartPose.from_array(self.start_poses[index])

    def missing_fraction(self) -> float:
        """Fraction of (frame, dof) values that are missing."""
        return float(1.0 - self.mask.mean()) if self.mask.size else 0.0

    def with_source(self, source: str) -> "MocapData":
        """A copy with another ``source`` string."""
        return replace(self, source=source)


def _fail(where: str, message: str) -> None:
    raise DataFormatError(f"{where}: {message}")


def _check_array(where: str, name: str, value, shape: tuple, kinds: str) -> None:
    if not isinstance(value, np.ndarray) or value.dtype.kind not in kinds:
        _fail(where, f"key {name!r} must be an array of kind {kinds!r}, got {type(value).__name__}"
              f"{'' if not isinstance(value, np.ndarray) else ' of dtype ' + str(value.dtype)}")
    if len(value.shape) != len(shape) or any(s is not None and s != v for s, v in zip(shape, value.shape)):
        pretty = tuple("T" if s is None else s for s in shape)
        _fail(where, f"key {name!r} has shape {value.shape}, expected {pretty}")


def _first_bad_frame(values: np.ndarray) -> int:
    bad = ~np.isfinite(values.reshape(values.shape[0], -1)).all(axis=1)
    return int(np.argmax(bad))


def validate(data, where: str) -> None:
    """Check shapes, dtypes, finiteness and sequence bookkeeping.

    Parameters
    ----------
    data : MocapData or any object with the same attributes
    where : str
        The file (or other origin) to name in error messages.

    Raises
    ------
    DataFormatError
        Naming ``where`` (the file) and the key or frame at fault.
    """
    _check_array(where, "frames", data.frames, (None, N_DOF), "f")
    T = data.frames.shape[0]
    if T == 0:
        _fail(where, "no frames")
    if not np.isfinite(data.frames).all():
        _fail(where, f"key 'frames' is not finite at frame {_first_bad_frame(data.frames)}")
    _check_array(where, "mask", data.mask, (T, N_DOF), "b")
    if not (np.isfinite(data.fps) and data.fps > 0):
        _fail(where, f"key 'fps' must be a positive number, got {data.fps!r}")
    if tuple(data.segments) != SEGMENTS:
        _fail(where, f"key 'segments' must be {SEGMENTS}, got {tuple(data.segments)}")
    _check_array(where, "sequence_starts", data.sequence_starts, (None,), "iu")
    starts = data.sequence_starts
    if starts.size == 0 or starts[0] != 0 or np.any(np.diff(starts) <= 0) or starts[-1] >= T:
        _fail(where, f"key 'sequence_starts' must start at 0 and increase strictly below {T}, got {starts[:8]}")
    _check_array(where, "start_poses", data.start_poses, (starts.size, 3), "f")
    if not np.isfinite(data.start_poses).all():
        _fail(where, "key 'start_poses' is not finite")
    _validate_optional(data, where, T)


def _validate_optional(data: MocapData, where: str, T: int) -> None:
    if (data.world_pos_mm is None) != (data.world_rot is None):
        _fail(where, "keys 'world_pos_mm' and 'world_rot' must come together")
    if data.world_pos_mm is not None:
        _check_array(where, "world_pos_mm", data.world_pos_mm, (T, N_SEGMENTS, 3), "f")
        _check_array(where, "world_rot", data.world_rot, (T, N_SEGMENTS, 3, 3), "f")
        for name in ("world_pos_mm", "world_rot"):
            values = getattr(data, name)
            if not np.isfinite(values).all():
                _fail(where, f"key {name!r} is not finite at frame {_first_bad_frame(values)}")
    if data.phase is not None:
        _check_array(where, "phase", data.phase, (T,), "i")
        if not np.isin(data.phase, (-1, 0, 1)).all():
            _fail(where, "key 'phase' must hold only -1, 0 or 1")


def save(path: str | Path, data: MocapData) -> None:
    """Write ``data`` to ``path`` (``.npz``, compressed).

    Parameters
    ----------
    path : str or Path
        Destination; parent folders must exist.
    data : MocapData
    """
    arrays = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION, dtype=np.int64),
        "frames": data.frames.astype(np.float64),
        "mask": data.mask.astype(bool),
        "fps": np.array(float(data.fps)),
        "segments": np.array(data.segments),
        "sequence_starts": data.sequence_starts.astype(np.int64),
        "start_poses": data.start_poses.astype(np.float64),
        "source": np.array(data.source),
    }
    if data.world_pos_mm is not None:
        arrays["world_pos_mm"] = data.world_pos_mm.astype(np.float64)
        arrays["world_rot"] = data.world_rot.astype(np.float64)
    if data.phase is not None:
        arrays["phase"] = data.phase.astype(np.int8)
    try:
        with open(path, "wb") as handle:
            np.savez_compressed(handle, **arrays)
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot write: {exc.strerror}", hint="check the folder exists and is writable") from exc


def _read_npz(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {key: npz[key] for key in npz.files}
    except FileNotFoundError as exc:
        raise DataFormatError(f"{path}: no such file", hint="check the path") from exc
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise DataFormatError(f"{path}: not a readable .npz container ({exc})") from exc


def load(path: str | Path) -> MocapData:
    """Read and validate a container written by :func:`save`.

    Raises
    ------
    DataFormatError
        If the file is missing, truncated, of another format or version, or
        any key is absent or malformed (the message names the key or frame).
    """
    path = Path(path)
    raw = _read_npz(path)
    missing = [key for key in _REQUIRED if key not in raw]
    if missing:
        _fail(str(path), f"missing key(s) {missing}; not a {FORMAT} container")
    if str(raw["format"]) != FORMAT:
        _fail(str(path), f"key 'format' is {str(raw['format'])!r}, expected {FORMAT!r}")
    if int(raw["version"]) != VERSION:
        _fail(str(path), f"key 'version' is {int(raw['version'])}, this vpigeon reads version {VERSION}")
    try:
        fps = float(raw["fps"])
    except (TypeError, ValueError):
        _fail(str(path), "key 'fps' is not a number")
    fields = dict(
        frames=raw["frames"], mask=raw["mask"], fps=fps,
        sequence_starts=raw["sequence_starts"], start_poses=raw["start_poses"],
        source=str(raw["source"]), segments=tuple(str(s) for s in np.atleast_1d(raw["segments"])),
        world_pos_mm=raw.get("world_pos_mm"), world_rot=raw.get("world_rot"), phase=raw.get("phase"),
    )
    validate(SimpleNamespace(**fields), str(path))
    return MocapData(**fields)
