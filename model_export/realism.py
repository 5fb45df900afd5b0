"""Realism of generated motion against test data: does the bird walk like the data?

Every figure is computed the same way on the test data and on the generated
motion (several seeds), from un-normalised 24-dof frames integrated to world
coordinates from the origin (:func:`controller.kinematics.representation_to_world`):

- ``turn_rate``: body heading change over a sliding window of
  ``WINDOW_S`` = 0.5 s, deg/s (one sample per frame);
- ``speed``: body ground-plane displacement over the same window, mm/s;
- ``bob_freq``: 1 / time between consecutive thrust onsets of the head-bob
  detector (:func:`model_export.headbob.detect_phases` on the head path
  length), Hz;
- ``hold_s``, ``thrust_s``: durations of the detected hold and thrust
  stretches, s;
- ``duty_factor``: per foot cycle (stance onset to the next stance onset),
  the share of frames in stance; a foot is in stance while its smoothed
  ground-plane speed is below ``STANCE_FRACTION`` x the **data's** median
  body speed;
- ``lr_phase``: left/right alternation, for each left-foot stance onset its
  phase in the right foot's cycle (0..1; 0.5 is strict alternation);
- ``heading_10s``: net heading change over consecutive 10 s windows, deg.

Each has a two-sample Kolmogorov-Smirnov distance (``scipy.stats.ks_2samp``)
between data and model. Also:

- ``seed_corr_max``: the largest |Pearson correlation| between any two
  seeds' head forward offset (column 6, mm) and, separately, their turn-rate
  series, after the first ``SETTLE_S`` = 5 s (half the run if it is
  shorter than 10 s);
- ``circling``: True if any seed's mean turn rate after settling exceeds
  ``CIRCLING_DEG_S`` = 12 deg/s in magnitude (a full circle every 30 s or
  faster);
- ``hold_path_std_mm``: Table 1's hold-phase head path-length std (mean
  within-stretch std) of data and model.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from scipy.signal import savgol_filter
from scipy.stats import ks_2samp

from controller.kinematics import StartPose, representation_to_world
from model_export import headbob

WINDOW_S = 0.5
SETTLE_S = 5.0
CIRCLING_DEG_S = 12.0
STANCE_FRACTION = 0.25
HEADING_WINDOW_S = 10.0
#: metric name -> (label, unit)
METRICS = {"turn_rate": ("body turn rate", "deg/s"), "speed": ("ground speed", "mm/s"),
           "bob_freq": ("head-bob frequency", "Hz"), "hold_s": ("hold duration", "s"),
           "thrust_s": ("thrust duration", "s"), "duty_factor": ("foot duty factor", ""),
           "lr_phase": ("left/right phase", "cycle"),
           "heading_10s": ("net heading change per 10 s", "deg")}


def world_series(frames: np.ndarray) -> dict:
    """Body xy (T, 2) mm, heading (T,) rad and feet xy (T, 2, 2) mm of one sequence (T, 24)."""
    pos, _ = representation_to_world(np.asarray(frames, np.float64), StartPose(np.zeros(2), 0.0))
    heading = np.cumsum(frames[:, 3])
    return {"body_xy": pos[:, 0, :2], "heading": heading, "feet_xy": pos[:, 2:4, :2]}


def windowed_rates(series: dict, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Turn rate (deg/s) and ground speed (mm/s) over ``WINDOW_S``, one per window start."""
    w = max(1, int(round(WINDOW_S * fps)))
    if len(series["heading"]) <= w:
        return np.zeros(0), np.zeros(0)
    seconds = w / fps
    turn = np.degrees(series["heading"][w:] - series["heading"][:-w]) / seconds
    xy = series["body_xy"]
    speed = np.linalg.norm(xy[w:] - xy[:-w], axis=1) / seconds
    return turn, speed


def stance(foot_xy: np.ndarray, fps: float, threshold_mm_s: float) -> np.ndarray:
    """Stance flags (T,) of one foot from its ground-plane path (T, 2): smoothed speed < threshold."""
    T = len(foot_xy)
    window = max(5, int(round(0.1 * fps)) | 1)
    if T < window:
        return np.zeros(T, bool)
    vel = savgol_filter(foot_xy, window, 2, deriv=1, axis=0) * fps
    return np.linalg.norm(vel, axis=1) < threshold_mm_s


def _onsets(flags: np.ndarray) -> np.ndarray:
    return np.flatnonzero(np.diff(flags.astype(np.int8)) == 1) + 1


def gait_samples(feet_xy: np.ndarray, fps: float, threshold_mm_s: float) -> tuple[list, list]:
    """Duty factors of every full foot cycle, and left-onset phases in the right cycle."""
    flags = [stance(feet_xy[:, k], fps, threshold_mm_s) for k in (0, 1)]
    onsets = [_onsets(f) for f in flags]
    duty = [float(f[a:b].mean()) for f, on in zip(flags, onsets) for a, b in zip(on[:-1], on[1:])]
    right = onsets[1]
    phase = []
    for t in onsets[0]:
        j = np.searchsorted(right, t, side="right")
        if 0 < j < len(right):
            phase.append(float((t - right[j - 1]) / (right[j] - right[j - 1])))
    return duty, phase


def bob_samples(frames: np.ndarray, fps: float) -> dict:
    """Head-bob frequency (Hz) per cycle and hold/thrust durations (s) of one sequence."""
    path = headbob.head_signals(frames)["path_length"]
    labels = headbob.detect_phases(path, fps)
    thrusts = headbob.stretches(labels, headbob.THRUST)
    holds = headbob.stretches(labels, headbob.HOLD)
    starts = np.array([a for a, _ in thrusts], float)
    return {"bob_freq": list(fps / np.diff(starts)) if len(starts) > 1 else [],
            "hold_s": [(b - a) / fps for a, b in holds],
            "thrust_s": [(b - a) / fps for a, b in thrusts]}


def motion_samples(sequences: list, fps: float, stance_threshold_mm_s: float) -> dict:
    """Every metric's samples pooled over ``sequences`` (each (T_s, 24) un-normalised)."""
    out = {name: [] for name in METRICS}
    hw = int(round(HEADING_WINDOW_S * fps))
    for frames in sequences:
        series = world_series(frames)
        turn, speed = windowed_rates(series, fps)
        out["turn_rate"] += list(turn)
        out["speed"] += list(speed)
        for key, values in bob_samples(frames, fps).items():
            out[key] += values
        duty, phase = gait_samples(series["feet_xy"], fps, stance_threshold_mm_s)
        out["duty_factor"] += duty
        out["lr_phase"] += phase
        h = series["heading"]
        out["heading_10s"] += list(np.degrees(h[hw::hw] - h[:-hw:hw])) if len(h) > hw else []
    return {k: np.asarray(v, float) for k, v in out.items()}


def settle_frames(runs: list, fps: float) -> int:
    """Frames skipped at the start of each run: SETTLE_S, or half a run shorter than 2 SETTLE_S."""
    n = min((len(r) for r in runs), default=0)
    return min(int(round(SETTLE_S * fps)), n // 2)


def seed_correlation(runs: list, fps: float) -> dict:
    """Largest |correlation| between two seeds' head offset and turn-rate series after settling."""
    skip = settle_frames(runs, fps)
    series = {"head_offset": [r[skip:, 6] for r in runs],
              "turn_rate": [windowed_rates(world_series(r[skip:]), fps)[0] for r in runs]}
    out = {}
    for name, rows in series.items():
        n = min(len(r) for r in rows)
        corr = [abs(float(np.corrcoef(a[:n], b[:n])[0, 1])) for a, b in combinations(rows, 2)
                if n > 2 and a[:n].std() > 0 and b[:n].std() > 0]
        out[name] = max(corr) if corr else None
    return out


def mean_turn_rates(runs: list, fps: float) -> list:
    """Each seed's mean turn rate after settling, deg/s."""
    skip = settle_frames(runs, fps)
    return [float(np.degrees(r[skip:, 3].mean()) * fps) for r in runs if len(r) > skip]


def _ks(a: np.ndarray, b: np.ndarray):
    return float(ks_2samp(a, b, method="asymp").statistic) if len(a) and len(b) else None


def _median(a: np.ndarray):
    return float(np.median(a)) if len(a) else None


def realism(data_sequences: list, model_runs: list, fps: float) -> tuple[dict, dict]:
    """The ``realism`` section of report.json and the samples for the histogram figure.

    Parameters
    ----------
    data_sequences : list of ndarray (T_s, 24)
        Un-normalised test data (runs with body and head observed).
    model_runs : list of ndarray (T, 24)
        Un-normalised generated motion, one per seed, same length.
    fps : float

    Returns
    -------
    section : dict
        ``<metric>_ks``, ``<metric>_median.{data,model}`` for every metric
        (``turn_rate_median_deg_s`` and ``speed_median_mm_s`` by unit),
        ``seed_corr``, ``seed_corr_max``, ``mean_turn_rate_deg_s``,
        ``circling``, ``hold_path_std_mm``, ``hold_path_std_ratio``.
    samples : dict
        ``{"data": {metric: array}, "model": {...}}``.
    """
    data_speed = np.concatenate([windowed_rates(world_series(s), fps)[1] for s in data_sequences])
    threshold = max(1.0, STANCE_FRACTION * float(np.median(data_speed))) if len(data_speed) else 1.0
    samples = {"data": motion_samples(data_sequences, fps, threshold),
               "model": motion_samples(model_runs, fps, threshold)}
    section: dict = {}
    for name in METRICS:
        d, m = samples["data"][name], samples["model"][name]
        section[f"{name}_ks"] = _ks(d, m)
        section[f"{name}_median"] = {"data": _median(d), "model": _median(m)}
        section[f"{name}_count"] = {"data": int(len(d)), "model": int(len(m))}
    section["turn_rate_median_deg_s"] = section["turn_rate_median"]
    section["speed_median_mm_s"] = section["speed_median"]
    section["abs_heading_10s_median_deg"] = {k: _median(np.abs(samples[k]["heading_10s"]))
                                            for k in samples}
    corr = seed_correlation(model_runs, fps) if len(model_runs) > 1 else {}
    section["seed_corr"] = corr
    values = [v for v in corr.values() if v is not None]
    section["seed_corr_max"] = max(values) if values else None
    rates = mean_turn_rates(model_runs, fps)
    section["mean_turn_rate_deg_s"] = rates
    section["circling"] = bool(any(abs(r) > CIRCLING_DEG_S for r in rates))
    hold = {k: headbob.analyse(v, fps).table()["hold"]["path_length"]
            for k, v in (("data", data_sequences), ("model", model_runs))}
    section["hold_path_std_mm"] = hold
    section["hold_path_std_ratio"] = (hold["model"] / hold["data"]
                                      if hold["data"] and np.isfinite(hold["data"]) else None)
    section["stance_threshold_mm_s"] = threshold
    section["settings"] = {"window_s": WINDOW_S, "settle_s": settle_frames(model_runs, fps) / fps,
                           "seeds": len(model_runs),
                           "seconds": (len(model_runs[0]) / fps) if model_runs else 0.0,
                           "circling_deg_s": CIRCLING_DEG_S}
    return section, samples
