"""Head-bob analysis (Table 1, Fig. 3 of Zeiler et al. 2009).

Signals, from world coordinates (``controller.kinematics.representation_to_world``):

- ``path_length``: cumulative ground-plane (x, y) path length of the head, mm;
- ``yaw``: head yaw about world z (``atan2(R[1,0], R[0,0])``, unwrapped), deg.

Phase detection (the paper: "where the empirical second derivative of the
series is a minimum or a maximum"): a Savitzky-Golay second derivative
(window ``smooth_s``) of a monotone progress series is searched for maxima
(thrust onset: the head accelerates) and minima (thrust end). A stretch from
a minimum to the next maximum is a **hold**, from a maximum to the next
minimum a **thrust**; stretches between two extrema of the same kind stay
unassigned. The progress series is the path length itself, and for yaw the
cumulative absolute yaw change (yaw itself can turn either way in a thrust).

Table 1 value for a signal and phase: the mean over that phase's stretches of
the standard deviation of the signal within the stretch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks, savgol_filter

from controller.kinematics import StartPose, representation_to_world

HOLD, THRUST, UNASSIGNED = 0, 1, -1
SIGNALS = ("path_length", "yaw")
PHASES = {HOLD: "hold", THRUST: "thrust"}


def head_signals(frames: np.ndarray, start: StartPose | None = None) -> dict[str, np.ndarray]:
    """Head path length (mm) and yaw (deg) of one sequence.

    Parameters
    ----------
    frames : ndarray of shape (T, 24)
        Un-normalised representation frames.
    start : StartPose, optional
        Defaults to the origin, heading 0 (path length and yaw std do not
        depend on it).

    Returns
    -------
    dict with ``path_length`` (T,) mm and ``yaw`` (T,) deg.
    """
    start = start or StartPose(np.zeros(2), 0.0)
    pos, rot = representation_to_world(np.asarray(frames, dtype=np.float64), start)
    step = np.linalg.norm(np.diff(pos[:, 1, :2], axis=0), axis=1)
    path = np.concatenate([[0.0], np.cumsum(step)])
    yaw = np.degrees(np.unwrap(np.arctan2(rot[:, 1, 1, 0], rot[:, 1, 0, 0])))
    return {"path_length": path, "yaw": yaw}


def _progress(name: str, series: np.ndarray) -> np.ndarray:
    if name == "yaw":
        return np.concatenate([[0.0], np.cumsum(np.abs(np.diff(series)))])
    return series


def detect_phases(progress: np.ndarray, fps: float, smooth_s: float = 0.1,
                  min_gap_s: float = 0.15, prominence: float = 0.3,
                  edge_fraction: float = 0.35) -> np.ndarray:
    """Label each frame hold / thrust / unassigned from 2nd-derivative extrema.

    A thrust is found by its core, a maximum of the second derivative ``d2``
    (the head accelerates) followed by a minimum (it decelerates), and then
    widened to the **whole thrust**: back from the maximum while
    ``d2 > level`` and on from the minimum while ``d2 < -level``, with
    ``level = edge_fraction * max(d2[max], -d2[min])``, i.e. from where the
    head starts to accelerate to where it has stopped. The frames between two thrusts are
    a hold. Frames before the first and after the last detected extremum, and
    between extrema that do not pair, are unassigned.

    Parameters
    ----------
    progress : ndarray of shape (T,)
        Monotone progress series (path length in mm, or cumulative |yaw|).
    fps : float
    smooth_s : float
        Savitzky-Golay window of the second derivative, seconds.
    min_gap_s : float
        Minimum time between two extrema of the same kind, seconds.
    prominence : float
        Minimum peak prominence, as a fraction of the std of the derivative.
    edge_fraction : float
        Where a thrust begins and ends, as a fraction of its extrema.

    Returns
    -------
    labels : ndarray of int8, shape (T,)
        0 hold, 1 thrust, -1 unassigned.
    """
    T = len(progress)
    labels = np.full(T, UNASSIGNED, np.int8)
    window = max(5, int(round(smooth_s * fps)) | 1)
    if T < window + 2:
        return labels
    d2 = savgol_filter(progress, window, 3, deriv=2)
    scale = prominence * (d2.std() + 1e-300)
    gap = max(1, int(round(min_gap_s * fps)))
    maxima, _ = find_peaks(d2, distance=gap, prominence=scale)
    minima, _ = find_peaks(-d2, distance=gap, prominence=scale)
    events = _alternating(sorted([(i, 1) for i in maxima] + [(i, -1) for i in minima]), d2)
    thrusts = _whole_thrusts(events, d2, edge_fraction)
    for a, b in thrusts:
        labels[a:b] = THRUST
    for (_, end), (start, _) in zip(thrusts[:-1], thrusts[1:]):
        labels[end:start] = HOLD
    return labels


def _whole_thrusts(events: list, d2: np.ndarray, edge_fraction: float) -> list:
    """``(start, stop)`` of each thrust: a max -> min pair of ``events``, widened to its edges.

    Holds lie between consecutive thrusts, so only thrusts whose neighbours
    are thrusts one event pair away bound a hold; a thrust never grows past
    the neighbouring events.
    """
    out = []
    for j, (a, kind) in enumerate(events[:-1]):
        if kind != 1:
            continue
        b = events[j + 1][0]
        lo = events[j - 1][0] if j > 0 else 0
        hi = events[j + 2][0] if j + 2 < len(events) else len(d2) - 1
        level = edge_fraction * max(d2[a], -d2[b])
        start = a
        while start > lo and d2[start - 1] > level:
            start -= 1
        stop = b + 1
        while stop <= hi and d2[stop] < -level:
            stop += 1
        out.append((start, stop))
    return out


def _alternating(events: list, d2: np.ndarray) -> list:
    """Merge runs of same-kind extrema, keeping the strongest, so kinds alternate."""
    out: list = []
    for index, kind in events:
        if out and out[-1][1] == kind:
            if abs(d2[index]) > abs(d2[out[-1][0]]):
                out[-1] = (index, kind)
        else:
            out.append((index, kind))
    return out


def stretches(labels: np.ndarray, phase: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of each maximal run of ``labels == phase``."""
    is_phase = np.concatenate([[False], labels == phase, [False]])
    edges = np.flatnonzero(np.diff(is_phase.astype(np.int8)))
    return list(zip(edges[0::2], edges[1::2]))


def phase_stds(series: np.ndarray, labels: np.ndarray, phase: int) -> list:
    """Std of ``series`` within each of the phase's stretches of >= 3 frames."""
    return [float(series[a:b].std()) for a, b in stretches(labels, phase) if b - a >= 3]


@dataclass
class HeadBob:
    """Head-bob figures of one or more motions.

    Attributes
    ----------
    signals : list of dict of str -> ndarray (T,)
        Per sequence: ``path_length`` (mm), ``yaw`` (deg).
    labels : list of dict of str -> ndarray (T,) int8
        Per sequence: phase labels detected on each signal.
    stds : dict
        ``stds[phase][signal]`` = list of within-stretch stds (mm or deg).
    """

    signals: list
    labels: list
    stds: dict

    def table(self) -> dict:
        """``table[phase][signal]`` = mean within-stretch std (NaN if none)."""
        return {ph: {n: float(np.mean(v)) if v else float("nan") for n, v in d.items()}
                for ph, d in self.stds.items()}

    def counts(self) -> dict:
        """``counts[phase][signal]`` = number of stretches."""
        return {ph: {n: len(v) for n, v in d.items()} for ph, d in self.stds.items()}


def analyse(sequences: list, fps: float, starts: list | None = None) -> HeadBob:
    """Table-1 figures of un-normalised sequences, each (T_s, 24), pooled."""
    result = HeadBob([], [], {PHASES[p]: {n: [] for n in SIGNALS} for p in PHASES})
    for i, frames in enumerate(sequences):
        signals = head_signals(frames, None if starts is None else starts[i])
        labels = {n: detect_phases(_progress(n, s), fps) for n, s in signals.items()}
        result.signals.append(signals)
        result.labels.append(labels)
        for p, ph in PHASES.items():
            for n in SIGNALS:
                result.stds[ph][n] += phase_stds(signals[n], labels[n], p)
    return result


def precision_recall(detected: np.ndarray, truth: np.ndarray) -> dict:
    """Frame-wise precision / recall of detected hold vs ground-truth hold.

    Parameters
    ----------
    detected : ndarray of int8, shape (T,)
        Labels from :func:`detect_phases`.
    truth : ndarray of int8, shape (T,)
        Ground truth (0 hold, 1 thrust, -1 unknown: frames left out).
    """
    keep = truth >= 0
    det, tru = detected[keep] == HOLD, truth[keep] == HOLD
    tp = float(np.sum(det & tru))
    return {"precision": tp / max(det.sum(), 1), "recall": tp / max(tru.sum(), 1),
            "frames": int(keep.sum())}
