"""Load any supported mocap file into the container, and the importers' common step.

:func:`load_any` picks the importer by extension (``.npz`` container,
``.bvh``, ``.c3d``). :func:`from_world_poses` turns world segment poses with
an observed/missing flag per segment into a :class:`MocapData` (gap filling,
representation, mask) and is shared by every importer and the synthetic
pigeon.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from controller.kinematics import N_DOF, N_SEGMENTS, SEGMENTS, world_to_representation
from model_export.container import MocapData
from model_export.resample import fill_gaps
from vpigeon.errors import DataFormatError

SUPPORTED = (".npz", ".bvh", ".c3d")
log = logging.getLogger(__name__)


def parse_map(text: str, what: str) -> dict[str, str]:
    """Parse a segment map into a dict, one entry per segment.

    Accepted forms (pairs separated by ``;`` or ``,``; a marker list by ``,``
    inside a ``;``-separated map, or by ``+``)::

        body=Hips,head=Head,left_foot=LeftFoot,right_foot=RightFoot
        body=B1,B2,B3;head=H1,H2,H3;left_foot=L1,L2,L3;right_foot=R1,R2,R3
        body=B1+B2+B3,head=H1+H2+H3,left_foot=L1+L2+L3,right_foot=R1+R2+R3

    Parameters
    ----------
    text : str
    what : str
        Named in errors (``--segments`` or ``--markers``).

    Returns
    -------
    dict
        Segment name -> value: the joint name, or ``+``-joined marker names.
    """
    result: dict[str, list[str]] = {}
    current = None
    for item in (t.strip() for t in text.replace(";", ",").split(",")):
        if not item:
            continue
        name, sep, value = item.partition("=")
        if not sep:
            if current is None:
                raise DataFormatError(f"{what}: {item!r} is not of the form segment=NAME",
                                      hint="write e.g. body=Hips,head=Head,left_foot=LeftFoot,right_foot=RightFoot")
            result[current] += [v.strip() for v in item.split("+") if v.strip()]
            continue
        current, value = name.strip(), value.strip()
        if not value:
            raise DataFormatError(f"{what}: {item!r} is not of the form segment=NAME",
                                  hint="write e.g. body=Hips,head=Head,left_foot=LeftFoot,right_foot=RightFoot")
        if current not in SEGMENTS:
            raise DataFormatError(f"{what}: unknown segment {current!r}; segments are {', '.join(SEGMENTS)}",
                                  hint="name one entry per segment: body, head, left_foot, right_foot")
        result[current] = [v.strip() for v in value.split("+") if v.strip()]
    missing = [s for s in SEGMENTS if s not in result]
    if missing:
        raise DataFormatError(f"{what}: no entry for segment(s) {', '.join(missing)}",
                              hint="name one entry per segment: body, head, left_foot, right_foot")
    return {k: "+".join(v) for k, v in result.items()}


def unknown_names_error(path, what: str, unknown: list[str], available: list[str],
                        option: str) -> DataFormatError:
    """The error for map entries the file does not have: names them and lists the file's."""
    shown = ", ".join(available[:200]) + (f", ... ({len(available)} in all)" if len(available) > 200 else "")
    return DataFormatError(f"{path}: unknown {what}(s) {', '.join(unknown)}; the file has {shown}",
                           hint=f"fix {option} with names the file has (`vpigeon info {path}` lists them)")


#: plausible median body-to-foot distances of a walking animal, mm (2 m and 5 mm)
PLAUSIBLE_FOOT_DISTANCE_MM = (5.0, 2000.0)


def check_scale(data: MocapData, option_hint: str) -> str | None:
    """A warning (logged, and returned) when the skeleton's scale is implausible.

    The median body-to-foot distance over frames and both feet should lie in
    :data:`PLAUSIBLE_FOOT_DISTANCE_MM`; outside it the units are most likely
    wrong (a file in cm read as m gives 10x).
    """
    if data.world_pos_mm is None or data.n_frames == 0:
        return None
    dist = np.linalg.norm(data.world_pos_mm[:, 2:4] - data.world_pos_mm[:, :1], axis=-1)
    median = float(np.median(dist))
    lo, hi = PLAUSIBLE_FOOT_DISTANCE_MM
    if lo <= median <= hi:
        return None
    message = (f"warning: {data.source}: the median body-to-foot distance is {median:.4g} mm, outside "
               f"{lo:g} mm to {hi:g} mm; the length unit is probably wrong ({option_hint})")
    log.warning(message)
    return message


def mask_from_valid(valid: np.ndarray, sequence_starts: np.ndarray) -> np.ndarray:
    """The (T, 24) observed mask implied by per-segment observation flags.

    Body displacement and heading change need the body at this and the
    previous frame; head and feet need their segment and the body.

    Parameters
    ----------
    valid : ndarray of shape (T, 4), bool
    sequence_starts : ndarray of shape (S,), int

    Returns
    -------
    ndarray of shape (T, 24), bool
    """
    T = valid.shape[0]
    body = valid[:, 0]
    body_prev = np.concatenate(([True], body[:-1]))
    body_prev[sequence_starts] = True
    mask = np.zeros((T, N_DOF), bool)
    mask[:, [0, 1, 3]] = (body & body_prev)[:, None]
    mask[:, [2, 4, 5]] = body[:, None]
    for k in range(1, N_SEGMENTS):
        mask[:, 6 * k:6 * k + 6] = (valid[:, k] & body)[:, None]
    return mask


#: observed positions farther than this from the origin are taken as corrupt (mm; 1000 km)
MAX_DISTANCE_MM = 1e9


def _check_poses(pos_mm: np.ndarray, rot: np.ndarray, valid: np.ndarray, source: str) -> None:
    """Reject observed poses that are not finite or absurdly far away, naming the frame."""
    finite = np.isfinite(pos_mm).all(axis=-1) & np.isfinite(rot).all(axis=(-2, -1))
    sane = finite & (np.abs(np.where(finite[..., None], pos_mm, 0.0)).max(axis=-1) <= MAX_DISTANCE_MM)
    bad = valid & ~sane
    if bad.any():
        t, k = np.argwhere(bad)[0]
        raise DataFormatError(f"{source}: frame {t}: the {SEGMENTS[k]} pose is not finite or more than "
                              f"1000 km from the origin", hint="check the file's units and values")


def from_world_poses(pos_mm: np.ndarray, rot: np.ndarray, valid: np.ndarray, fps: float,
                     sequence_starts: np.ndarray, source: str, phase: np.ndarray | None = None) -> MocapData:
    """Build a container from world segment poses.

    Parameters
    ----------
    pos_mm : ndarray of shape (T, 4, 3)
        World positions, mm (any value where not valid).
    rot : ndarray of shape (T, 4, 3, 3)
        World rotations (any rotation where not valid).
    valid : ndarray of shape (T, 4), bool
        True where the segment was observed.
    fps : float
    sequence_starts : ndarray of shape (S,)
    source : str
        Path or description, also named in errors.
    phase : ndarray of shape (T,), int8, optional

    Returns
    -------
    MocapData
        Gaps filled by interpolation (see :func:`model_export.resample.fill_gaps`),
        world poses kept, mask from :func:`mask_from_valid`.
    """
    _check_poses(pos_mm, rot, valid, source)
    starts = np.asarray(sequence_starts, dtype=np.int64)
    bounds = list(zip(starts, list(starts[1:]) + [pos_mm.shape[0]]))
    filled_pos, filled_rot = np.empty_like(pos_mm, dtype=float), np.empty_like(rot, dtype=float)
    frames = np.empty((pos_mm.shape[0], N_DOF))
    start_poses = np.empty((len(bounds), 3))
    for i, (a, b) in enumerate(bounds):
        where = f"{source} (sequence {i}, frames {a}-{b - 1})"
        p, r = fill_gaps(pos_mm[a:b], rot[a:b], valid[a:b], where)
        filled_pos[a:b], filled_rot[a:b] = p, r
        frames[a:b], start = world_to_representation(p, r)
        start_poses[i] = start.as_array()
    return MocapData(frames=frames, mask=mask_from_valid(valid, starts), fps=float(fps),
                     sequence_starts=starts, start_poses=start_poses, source=source,
                     world_pos_mm=filled_pos, world_rot=filled_rot,
                     phase=None if phase is None else np.asarray(phase, np.int8))


def load_any(path: str | Path, segments: str | None = None, markers: str | None = None,
             fps: float | None = None, bvh_units: str = "m", bvh_up: str = "y") -> MocapData:
    """Load a ``.npz`` container, ``.bvh`` or ``.c3d`` file as a container.

    Parameters
    ----------
    path : str or Path
    segments : str, optional
        BVH segment map, e.g. ``body=Hips,head=Head,left_foot=LeftFoot,right_foot=RightFoot``.
    markers : str, optional
        C3D marker map, e.g. ``body=B1,B2,B3;head=H1,H2,H3;...`` or
        ``body=B1+B2+B3,head=H1+H2+H3,...`` (>= 3 per segment).
    fps : float, optional
        Resample to this frame rate.
    bvh_units : str
        Length unit of the BVH file: ``m`` (default), ``cm``, ``mm`` or ``in``
        (a BVH file does not say).
    bvh_up : str
        Up axis of the BVH file: ``y`` (default, BVH convention) or ``z``.

    Returns
    -------
    MocapData
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED:
        raise DataFormatError(f"{path}: unsupported extension {suffix!r}; supported: {', '.join(SUPPORTED)}")
    if not path.is_file():
        raise DataFormatError(f"{path}: no such file", hint="check the path")
    if suffix == ".npz":
        from model_export.container import load
        data = load(path)
    elif suffix == ".bvh":
        if segments is None:
            raise DataFormatError(f"{path}: a BVH file needs a segment map",
                                  hint="pass --segments body=JOINT,head=JOINT,left_foot=JOINT,right_foot=JOINT "
                                       "(`vpigeon info FILE` lists the joints)")
        from model_export.bvh import load_bvh
        data = load_bvh(path, parse_map(segments, "--segments"), units=bvh_units, up=bvh_up)
        check_scale(data, f"read with --bvh-units {bvh_units}; try another --bvh-units")
    else:
        if markers is None:
            raise DataFormatError(f"{path}: a C3D file needs a marker map",
                                  hint="pass --markers 'body=M1,M2,M3;head=...;left_foot=...;right_foot=...' "
                                       "(`vpigeon info FILE` lists the markers)")
        from model_export.c3d_io import load_c3d
        data = load_c3d(path, parse_map(markers, "--markers"))
        check_scale(data, "check the file's POINT:UNITS")
    if fps is not None:
        from model_export.resample import resample
        data = resample(data, fps)
    return data
