"""A kinematic walking pigeon: ground-truth segment poses, markers and labels.

Everything is driven by one gait phase ``phi`` (in steps; step k spans
``k <= phi < k + 1``), integrated from a step frequency that follows the
walking speed:

* body: steady forward motion along a heading that turns, with speed changes
  and slight sway, bounce, surge and roll at step/stride frequency;
* feet: the left foot swings in even steps, the right in odd ones; a planted
  foot is exactly still in the world;
* head: each step begins with a hold (head fixed in world translation, pitch
  and yaw apart from a small slip), then a thrust of constant duration that
  carries it about one step length to the next hold; labels 0 hold, 1 thrust.

Markers are placed on the segments (layouts in synth_params.toml), noised,
occluded in runs of frames, and fitted back to segment poses with the same
rigid fit the C3D importer uses, so the container, the C3D file and the BVH
file describe the same measured poses. Parameters and their sources:
``synth_params.toml`` and docs/data.md.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

from controller.kinematics import SEGMENTS, expmap_to_rotmat, rotz
from model_export.c3d_io import fit_segments
from model_export.container import MocapData
from model_export.io import from_world_poses
from vpigeon.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DEFAULT_PARAMS = Path(__file__).with_name("synth_params.toml")
_MARGIN_S = 2.0  # simulated before and after each sequence so every step has neighbours


@dataclass(frozen=True)
class SynthParams:
    """Synthetic pigeon parameters: ``[section] key`` of the TOML is field ``section_key``.

    Units and sources are documented in ``synth_params.toml``.
    """

    capture_fps: float
    capture_marker_noise_mm: float
    sequences_min_seconds: float
    sequences_max_seconds: float
    sequences_start_radius_mm: float
    body_length_mm: float
    body_height_mm: float
    body_pitch_deg: float
    body_sway_mm: float
    body_bounce_mm: float
    body_surge_fraction: float
    body_roll_deg: float
    body_half_width_mm: float
    speed_min_mm_s: float
    speed_max_mm_s: float
    speed_segment_seconds: tuple
    speed_smooth_seconds: float
    turning_straight_probability: float
    turning_min_rate_deg_s: float
    turning_max_rate_deg_s: float
    turning_segment_seconds: tuple
    turning_meander_deg_s: float
    pauses_per_s: float
    pauses_seconds: tuple
    pauses_ramp_seconds: float
    gait_step_length_mm: tuple
    gait_thrust_seconds: float
    gait_min_hold_fraction: float
    gait_swing_fraction: float
    gait_swing_height_mm: float
    gait_swing_pitch_deg: float
    gait_toe_out_deg: float
    gait_foot_height_mm: float
    head_forward_mm: float
    head_up_mm: float
    head_slip_mm_s: float
    head_yaw_slip_deg_s: float
    head_yaw_sd_deg: float
    head_pitch_deg: float
    head_pitch_sd_deg: float
    occlusion_foot_gaps_per_s: float
    occlusion_foot_gap_frames: tuple
    occlusion_marker_dropouts_per_s: float
    occlusion_marker_dropout_frames: tuple
    markers_body: tuple
    markers_head: tuple
    markers_left_foot: tuple
    markers_right_foot: tuple

    def layouts(self) -> list[np.ndarray]:
        """Marker layouts per segment, each ``(M, 3)`` mm in segment coordinates."""
        return [np.array(getattr(self, f"markers_{s}"), dtype=float) for s in SEGMENTS]


def _freeze(value):
    return tuple(_freeze(v) for v in value) if isinstance(value, list) else value


def load_params(path: str | Path | None = None) -> SynthParams:
    """Read synth parameters from TOML (default: the bundled ``synth_params.toml``).

    Raises
    ------
    ConfigError
        Naming the missing or unknown ``section.key``.
    """
    path = Path(path or DEFAULT_PARAMS)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read synth parameters ({exc})", hint="fix the TOML file") from exc
    flat = {f"{section}_{key}": _freeze(value) for section, table in raw.items() for key, value in table.items()}
    names = {f.name for f in fields(SynthParams)}
    unknown, missing = sorted(set(flat) - names), sorted(names - set(flat))
    if unknown or missing:
        pretty = lambda ks: ", ".join(k.replace("_", ".", 1) for k in ks)  # noqa: E731
        raise ConfigError(f"{path}: unknown key(s) [{pretty(unknown)}], missing key(s) [{pretty(missing)}]",
                          hint="compare with model_export/synth_params.toml")
    return SynthParams(**flat)


def _segmented_process(rng: np.random.Generator, n: int, fps: float, seconds: tuple, draw, smooth_s: float) -> np.ndarray:
    """Piecewise-constant random targets, smoothed: ``(n,)``."""
    values = np.empty(n)
    t = 0
    while t < n:
        length = max(1, int(rng.uniform(*seconds) * fps))
        values[t:t + length] = draw()
        t += length
    return gaussian_filter1d(values, smooth_s * fps, mode="nearest")


def _turn_rate(rng: np.random.Generator, p: SynthParams) -> float:
    """Target turn rate of one segment (rad/s): straight with a meander, or a turning bout."""
    if rng.random() < p.turning_straight_probability:
        return float(np.deg2rad(p.turning_meander_deg_s * rng.standard_normal()))
    rate = rng.uniform(p.turning_min_rate_deg_s, p.turning_max_rate_deg_s)
    return float(np.deg2rad(rate if rng.random() < 0.5 else -rate))


#: gait phases this close to a whole step are snapped onto it (a pause stops there)
_SNAP_STEPS = 1e-9


def _time_lost(t: np.ndarray, start: float, length: float, ramp: float) -> np.ndarray:
    """Walking time lost by output time ``t`` (frames) to one pause, raised-cosine ramps.

    The clock's rate falls from 1 to 0 over ``[start - ramp, start]``, stays 0
    for ``length`` frames and rises back over ``ramp``; the loss is the exact
    integral of ``1 - rate``.
    """
    x = np.clip(t - (start - ramp), 0.0, ramp)
    y = np.clip(t - (start + length), 0.0, ramp)
    down = x / 2 - ramp / (2 * np.pi) * np.sin(np.pi * x / ramp)
    held = np.clip(t - start, 0.0, length)
    up = y / 2 + ramp / (2 * np.pi) * np.sin(np.pi * y / ramp)
    return down + held + up


def _pause_clock(rng: np.random.Generator, phi: np.ndarray, p: SynthParams) -> np.ndarray:
    """Walking time (frames, (n,)) at each output frame: it stands still during pauses.

    Pauses start at random (Poisson, ``pauses.per_s``) and are moved to the
    next start of a step, where the head begins its hold and both feet are
    planted, so the bird stands exactly still; the clock slows down and
    speeds up again over raised-cosine ramps of ``pauses.ramp_seconds``.
    """
    n, fps = phi.size, p.capture_fps
    frames = np.arange(n, dtype=float)
    clock = frames.copy()
    if p.pauses_per_s <= 0:
        return clock
    ramp = p.pauses_ramp_seconds * fps
    lost, plateaus = np.zeros(n), []
    t = rng.exponential(1.0 / p.pauses_per_s) * fps
    while t < n:
        walked = float(np.interp(t, frames, clock))
        stop = float(np.interp(np.floor(np.interp(walked, frames, phi)) + 1.0, phi, frames))
        start = stop + ramp / 2 + (t - walked)          # output time where the clock reaches stop
        length = rng.uniform(*p.pauses_seconds) * fps
        lost += _time_lost(frames, start, length, ramp)
        clock = frames - lost
        plateaus.append((start, length, stop))
        t = start + length + 2 * ramp + rng.exponential(1.0 / p.pauses_per_s) * fps
    for start, length, stop in plateaus:                  # exactly still, not to rounding
        clock[(frames >= start) & (frames <= start + length)] = stop
    return clock


def _minjerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 0 -> 1 on u in [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)


@dataclass
class _Path:
    """Body path of one (extended) sequence, per frame; all (n,) or (n, k)."""

    t: np.ndarray        # s
    phi: np.ndarray      # gait phase, steps
    heading: np.ndarray  # rad
    xy: np.ndarray       # (n, 2) mm, path without sway
    freq: np.ndarray     # steps/s

    def at(self, phi: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Interpolate per-frame ``values`` (n,) at gait phases ``phi``."""
        return np.interp(phi, self.phi, values)


def _body_path(rng: np.random.Generator, n: int, p: SynthParams) -> _Path:
    fps = p.capture_fps
    speed = _segmented_process(rng, n, fps, p.speed_segment_seconds,
                               lambda: rng.uniform(p.speed_min_mm_s, p.speed_max_mm_s), p.speed_smooth_seconds)
    turn = _segmented_process(rng, n, fps, p.turning_segment_seconds, lambda: _turn_rate(rng, p), p.speed_smooth_seconds)
    share = np.clip((speed - p.speed_min_mm_s) / (p.speed_max_mm_s - p.speed_min_mm_s), 0.0, 1.0)
    lo, hi = p.gait_step_length_mm
    freq = speed / (lo + (hi - lo) * share)
    phi = np.concatenate(([0.0], np.cumsum(freq[:-1]) / fps))
    heading = rng.uniform(-np.pi, np.pi) + np.concatenate(([0.0], np.cumsum(turn[:-1]) / fps))
    surge = 1.0 + p.body_surge_fraction * np.sin(2 * np.pi * phi)
    step = (speed * surge / fps)[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    radius = p.sequences_start_radius_mm * np.sqrt(rng.random())
    angle = rng.uniform(0, 2 * np.pi)
    xy = radius * np.array([np.cos(angle), np.sin(angle)]) + np.concatenate(([[0.0, 0.0]], np.cumsum(step[:-1], axis=0)))
    clock, frames = _pause_clock(rng, phi, p), np.arange(n, dtype=float)
    warp = lambda values: np.interp(clock, frames, values)  # noqa: E731
    phi_w = warp(phi)
    whole = np.round(phi_w)
    phi_w = np.where(np.abs(phi_w - whole) < _SNAP_STEPS, whole, phi_w)
    return _Path(t=frames / fps, phi=phi_w, heading=warp(heading),
                 xy=np.stack([warp(xy[:, 0]), warp(xy[:, 1])], axis=1), freq=warp(freq))


def _body_poses(path: _Path, p: SynthParams) -> tuple[np.ndarray, np.ndarray]:
    """Body positions (n, 3) mm and rotations (n, 3, 3)."""
    stride = np.pi * path.phi  # one stride = two steps
    lateral = p.body_sway_mm * np.sin(stride)
    pos = np.empty((path.t.size, 3))
    pos[:, 0] = path.xy[:, 0] - np.sin(path.heading) * lateral
    pos[:, 1] = path.xy[:, 1] + np.cos(path.heading) * lateral
    pos[:, 2] = p.body_height_mm + p.body_bounce_mm * np.cos(2 * stride)
    tilt = np.zeros((path.t.size, 3))
    tilt[:, 0] = np.deg2rad(p.body_roll_deg) * np.sin(stride)
    tilt[:, 1] = np.deg2rad(p.body_pitch_deg)
    return pos, rotz(path.heading) @ expmap_to_rotmat(tilt)


def _foot_plants(path: _Path, p: SynthParams, side: int, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Plant positions (n_steps, 3) and yaws (n_steps,) indexed by the swing step ending in them.

    ``side`` 0 is the left foot (swings in even steps), 1 the right.
    """
    k = np.arange(n_steps, dtype=float)
    mid = k + 1.0 + p.gait_swing_fraction / 2.0  # mid-stance phase
    heading = path.at(mid, path.heading)
    offset = p.body_half_width_mm * (1.0 if side == 0 else -1.0)
    plants = np.empty((n_steps, 3))
    plants[:, 0] = path.at(mid, path.xy[:, 0]) - np.sin(heading) * offset
    plants[:, 1] = path.at(mid, path.xy[:, 1]) + np.cos(heading) * offset
    plants[:, 2] = p.gait_foot_height_mm
    yaw = heading + np.deg2rad(p.gait_toe_out_deg) * (1.0 if side == 0 else -1.0)
    return plants, yaw


def _foot_poses(path: _Path, p: SynthParams, side: int) -> tuple[np.ndarray, np.ndarray]:
    """One foot's positions (n, 3) and rotations (n, 3, 3): stance still, swing arcs."""
    n_steps = int(path.phi[-1]) + 3
    plants, yaws = _foot_plants(path, p, side, n_steps)
    k = side + 2 * np.floor((path.phi - side) / 2.0).astype(int)  # latest swing step of this foot
    u = (path.phi - k) / p.gait_swing_fraction
    swinging = u < 1.0
    prev, cur = np.clip(k - 2, 0, n_steps - 1), np.clip(k, 0, n_steps - 1)
    s = np.where(swinging, _minjerk(u), 1.0)[:, None]
    pos = plants[prev] + (plants[cur] - plants[prev]) * s
    bump = np.where(swinging, np.sin(np.pi * np.clip(u, 0.0, 1.0)), 0.0)
    pos[:, 2] += p.gait_swing_height_mm * bump
    yaw = yaws[prev] + (yaws[cur] - yaws[prev]) * s[:, 0]
    pitch = np.zeros((path.t.size, 3))
    pitch[:, 1] = np.deg2rad(p.gait_swing_pitch_deg) * bump
    return pos, rotz(yaw) @ expmap_to_rotmat(pitch)


def _head_holds(rng: np.random.Generator, path: _Path, p: SynthParams, n_steps: int) -> dict:
    """Per-step hold: share of the step, mid time, position (k, 3), yaw and pitch."""
    k = np.arange(n_steps, dtype=float)
    freq = path.at(k + 0.5, path.freq)
    hold = np.maximum(p.gait_min_hold_fraction, 1.0 - p.gait_thrust_seconds * freq)
    mid = k + hold / 2.0
    heading = path.at(mid, path.heading)
    pos = np.empty((n_steps, 3))
    pos[:, 0] = path.at(mid, path.xy[:, 0]) + np.cos(heading) * p.head_forward_mm
    pos[:, 1] = path.at(mid, path.xy[:, 1]) + np.sin(heading) * p.head_forward_mm
    pos[:, 2] = p.body_height_mm + p.head_up_mm
    return {"share": hold, "t_mid": path.at(mid, path.t), "pos": pos, "heading": heading,
            "yaw": heading + np.deg2rad(p.head_yaw_sd_deg) * rng.standard_normal(n_steps),
            "pitch": np.deg2rad(p.head_pitch_deg + p.head_pitch_sd_deg * rng.standard_normal(n_steps))}


def _held_state(holds: dict, p: SynthParams, step: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Head position (m, 3) and yaw (m,) at times ``t`` within the hold of ``step`` (with slip)."""
    dt = t - holds["t_mid"][step]
    heading = holds["heading"][step]
    pos = holds["pos"][step].copy()
    pos[:, 0] += p.head_slip_mm_s * dt * np.cos(heading)
    pos[:, 1] += p.head_slip_mm_s * dt * np.sin(heading)
    return pos, holds["yaw"][step] + np.deg2rad(p.head_yaw_slip_deg_s) * dt


def _head_poses(rng: np.random.Generator, path: _Path, p: SynthParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Head positions (n, 3), rotations (n, 3, 3) and phase labels (n,) int8."""
    n_steps = int(path.phi[-1]) + 2
    holds = _head_holds(rng, path, p, n_steps)
    k = np.floor(path.phi).astype(int)
    frac = path.phi - k
    share = holds["share"][k]
    in_hold = frac < share
    pos, yaw = _held_state(holds, p, k, path.t)
    t_end = path.at(k + share, path.t)
    end_pos, end_yaw = _held_state(holds, p, k, t_end)
    next_pos, next_yaw = _held_state(holds, p, k + 1, path.at(k + 1.0, path.t))
    s = _minjerk((frac - share) / (1.0 - share))
    thrust = ~in_hold
    pos[thrust] = end_pos[thrust] + (next_pos[thrust] - end_pos[thrust]) * s[thrust, None]
    yaw[thrust] = end_yaw[thrust] + (next_yaw[thrust] - end_yaw[thrust]) * s[thrust]
    pitch = holds["pitch"][k]
    pitch[thrust] = pitch[thrust] + (holds["pitch"][k + 1][thrust] - pitch[thrust]) * s[thrust]
    tilt = np.zeros((path.t.size, 3))
    tilt[:, 1] = pitch
    return pos, rotz(yaw) @ expmap_to_rotmat(tilt), thrust.astype(np.int8)


def sequence_lengths(rng: np.random.Generator, n_frames: int, p: SynthParams) -> list[int]:
    """Split ``n_frames`` into trials of ``min_seconds`` to ``max_seconds``."""
    lo, hi = int(p.sequences_min_seconds * p.capture_fps), int(p.sequences_max_seconds * p.capture_fps)
    lengths: list[int] = []
    left = n_frames
    while left > 0:
        length = min(left, int(rng.integers(lo, hi + 1)))
        if left - length < lo:
            length = left
        lengths.append(length)
        left -= length
    return lengths


def true_sequence(rng: np.random.Generator, n: int, p: SynthParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground truth of one trial: positions (n, 4, 3) mm, rotations (n, 4, 3, 3), phase (n,)."""
    margin = int(_MARGIN_S * p.capture_fps)
    path = _body_path(rng, n + 2 * margin, p)
    parts = [_body_poses(path, p), None, _foot_poses(path, p, 0), _foot_poses(path, p, 1)]
    head_pos, head_rot, phase = _head_poses(rng, path, p)
    parts[1] = (head_pos, head_rot)
    keep = slice(margin, margin + n)
    pos = np.stack([part[0][keep] for part in parts], axis=1)
    rot = np.stack([part[1][keep] for part in parts], axis=1)
    return pos, rot, phase[keep]


def marker_labels(p: SynthParams) -> list[str]:
    """C3D point labels: ``body_1 ... right_foot_4`` in segment order."""
    return [f"{s}_{j + 1}" for s, layout in zip(SEGMENTS, p.layouts()) for j in range(len(layout))]


def marker_map(p: SynthParams) -> str:
    """The ``--markers`` map that names the synthetic markers (first three define each frame)."""
    labels = iter(marker_labels(p))
    return ",".join(f"{s}=" + "+".join(next(labels) for _ in layout) for s, layout in zip(SEGMENTS, p.layouts()))


def place_markers(pos_mm: np.ndarray, rot: np.ndarray, layouts: list[np.ndarray]) -> np.ndarray:
    """World marker positions ``(T, M, 3)`` mm from segment poses and layouts ``(M_k, 3)``."""
    return np.concatenate([pos_mm[:, k, None, :] + np.einsum("tij,mj->tmi", rot[:, k], layout)
                           for k, layout in enumerate(layouts)], axis=1)


def _gap_runs(rng: np.random.Generator, valid: np.ndarray, columns: list[int], rate_per_s: float,
              frames: tuple, fps: float, whole_group: bool) -> None:
    """Switch off runs of frames in ``valid`` (T, M): all ``columns`` or one at a time."""
    T = valid.shape[0]
    for _ in range(rng.poisson(rate_per_s * T / fps)):
        start = int(rng.integers(0, T))
        length = int(rng.integers(frames[0], frames[1] + 1))
        hidden = columns if whole_group else [columns[int(rng.integers(len(columns)))]]
        valid[start:start + length, hidden] = False


def occlusion(rng: np.random.Generator, T: int, p: SynthParams) -> np.ndarray:
    """Observed flags ``(T, M)``: whole-foot gaps and single-marker dropouts, as runs of frames."""
    sizes = [len(layout) for layout in p.layouts()]
    first = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    valid = np.ones((T, sum(sizes)), bool)
    for k in (2, 3):
        _gap_runs(rng, valid, list(range(first[k], first[k] + sizes[k])), p.occlusion_foot_gaps_per_s,
                  p.occlusion_foot_gap_frames, p.capture_fps, whole_group=True)
    _gap_runs(rng, valid, list(range(valid.shape[1])), p.occlusion_marker_dropouts_per_s,
              p.occlusion_marker_dropout_frames, p.capture_fps, whole_group=False)
    return valid


@dataclass(frozen=True)
class SynthResult:
    """A synthetic recording.

    Attributes
    ----------
    data : MocapData
        Measured poses (rigid fit of the noisy markers), mask, phase labels.
    markers_mm : ndarray of shape (T, M, 3), float32
        Noisy marker positions as stored in the C3D file.
    valid : ndarray of shape (T, M), bool
        False where a marker is occluded.
    labels : list of str
    true_pos_mm : ndarray of shape (T, 4, 3)
        Noise-free segment positions.
    true_rot : ndarray of shape (T, 4, 3, 3)
    """

    data: MocapData
    markers_mm: np.ndarray
    valid: np.ndarray
    labels: list
    true_pos_mm: np.ndarray
    true_rot: np.ndarray


def synthesize(n_frames: int, seed: int, params: SynthParams | None = None) -> SynthResult:
    """Generate ``n_frames`` of walking pigeon in several trials, deterministically per ``seed``."""
    p = params or load_params()
    if n_frames < 2:
        raise ConfigError(f"synth: --frames must be at least 2, got {n_frames}", hint="pass --frames 2 or more")
    rng = np.random.default_rng(seed)
    lengths = sequence_lengths(rng, n_frames, p)
    truth = [true_sequence(rng, n, p) for n in lengths]
    pos = np.concatenate([t[0] for t in truth])
    rot = np.concatenate([t[1] for t in truth])
    phase = np.concatenate([t[2] for t in truth])
    layouts = p.layouts()
    noise = p.capture_marker_noise_mm * rng.standard_normal((n_frames, sum(map(len, layouts)), 3))
    markers = (place_markers(pos, rot, layouts) + noise).astype(np.float32)
    valid = occlusion(rng, n_frames, p)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
    sizes = np.cumsum([0] + [len(layout) for layout in layouts])
    groups = [list(range(sizes[k], sizes[k + 1])) for k in range(len(layouts))]
    source = f"synth:seed={seed},frames={n_frames}"
    fit_pos, fit_rot, seg_valid = fit_segments(markers.astype(np.float64), valid, groups, source)
    data = from_world_poses(fit_pos, fit_rot, seg_valid, p.capture_fps, starts, source, phase)
    return SynthResult(data, markers, valid, marker_labels(p), pos, rot)


def write_exports(result: SynthResult, c3d_path: str | Path | None = None, bvh_path: str | Path | None = None) -> None:
    """Write the markers as C3D and the measured segment poses as BVH (one take, metres, y up)."""
    from model_export.bvh import write_bvh
    from model_export.c3d_io import write_c3d

    data = result.data
    if c3d_path is not None:
        write_c3d(c3d_path, result.markers_mm, result.valid, result.labels, data.fps, data.sequence_starts)
    if bvh_path is not None:
        write_bvh(bvh_path, data.world_pos_mm, data.world_rot, data.fps)
