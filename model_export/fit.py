"""Train a whole model (and the baselines) from mocap containers.

Used by ``vpigeon train`` (:mod:`model_export.cli_train`). Layer 1 is trained
on normalised complete frames; layer 2 on layer-1 hidden probabilities while
the data drives layer 1. The baselines (static 1- and 2-layer RBM, AR(N),
nearest neighbour) are trained on the same frames and saved under
``DIR/baselines/`` so ``vpigeon evaluate`` compares like with like:

- ``baselines/rbm/model.npz|json``: 2-layer static RBM (order-0 layers; its
  layer 1 is the 1-L RBM baseline)
- ``baselines/ar.npz``: ``coef (N*V, V)``, ``intercept (V,)``, ``resid_cov (V, V)``
- ``baselines/nn.npz``: ``frames (M, V)`` normalised training frames
"""

from __future__ import annotations

import hashlib
import platform
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from model_export import normalize
from model_export.baselines import ARModel, NearestNeighbour, fit_ar
from model_export.inference import layer1_hidden_history
from model_export.mirror import mirror_data
from model_export.params import CRBMModel, CRBMParams, load_model, save_model
from model_export.training import TrainConfig, train_layer
from vpigeon.errors import ModelError


@dataclass(frozen=True)
class TrainingData:
    """Complete, normalised training frames split into sequences.

    Attributes
    ----------
    frames_norm : ndarray of shape (T, V)
    sequence_starts : ndarray of int64, shape (S,)
    mean, std : ndarray of shape (V,)
    fps : float
    data_hash : str
        sha256 of the source containers' frames, mask and sequence_starts.
    sources : list of str
    """

    frames_norm: np.ndarray
    sequence_starts: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    fps: float
    data_hash: str
    sources: list

    def sequences(self) -> list[np.ndarray]:
        """The frames of each sequence, list of (T_s, V)."""
        return np.split(self.frames_norm, self.sequence_starts[1:])


def complete_runs(mask: np.ndarray, sequence_starts: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of every run of fully observed frames inside a sequence.

    Parameters
    ----------
    mask : ndarray of bool, shape (T, V)
    sequence_starts : ndarray of int, shape (S,)
    """
    complete = mask.all(axis=1)
    breaks = np.zeros(len(complete) + 1, bool)
    breaks[np.asarray(sequence_starts)] = True
    runs, start = [], None
    for t, ok in enumerate(complete):
        if breaks[t] or not ok:
            if start is not None:
                runs.append((start, t))
            start = t if ok else None
        elif start is None:
            start = t
    if start is not None:
        runs.append((start, len(complete)))
    return runs


def data_hash(datasets) -> str:
    """sha256 over each container's frames, mask and sequence_starts, in order."""
    digest = hashlib.sha256()
    for d in datasets:
        for array in (d.frames, d.mask, d.sequence_starts):
            digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


#: how the visible dims are scaled: name -> exponent of the AR innovation std (see below)
NORM_SCALES = {"zscore": 0.0, "sqrt": 0.5, "innovation": 1.0}


def innovation_std(frames_norm: np.ndarray, starts: np.ndarray, order: int,
                   ridge: float = 1e-3) -> np.ndarray:
    """Per-dim std (V,) of the AR(order) one-step residual of z-scored frames.

    The part of each dim the past does not predict; with sigma fixed to 1,
    scaling by it makes the Gaussian units' unit variance the size of that
    part (docs/results.md, "Normalisation").
    """
    resid = np.sqrt(np.diag(fit_ar(frames_norm, starts, order, ridge).resid_cov))
    return np.clip(resid, 1e-3, 1.0)


def prepare_training_data(datasets, norm: str = "zscore", order: int = 12,
                          mirror: bool = False) -> TrainingData:
    """Concatenate containers, drop incomplete frames, normalise.

    Parameters
    ----------
    datasets : list of MocapData
        Same fps.
    norm : {"zscore", "sqrt", "innovation"}
        ``zscore`` (the paper): ``(x - mean) / std``. ``innovation``: the
        std is further multiplied by :func:`innovation_std` (AR(``order``)
        residual std of the z-scored dim), so a dim's one-step unpredictable
        part has unit size; ``sqrt`` by its square root.
    order : int
        AR order of the innovation scale (the model's order).
    mirror : bool
        Also train on each container's left-right mirror image
        (:func:`model_export.mirror.mirror_data`); ``data_hash`` stays the
        hash of ``datasets`` as given.
    """
    fps = {float(d.fps) for d in datasets}
    if len(fps) != 1:
        raise ModelError(f"training files have different frame rates {sorted(fps)}",
                         hint="resample with --fps")
    pieces = []
    for d in list(datasets) + ([mirror_data(d) for d in datasets] if mirror else []):
        pieces += [d.frames[a:b] for a, b in complete_runs(d.mask, d.sequence_starts)]
    if not pieces:
        raise ModelError("no complete frames in the training data")
    lengths = np.array([len(p) for p in pieces])
    frames = np.concatenate(pieces)
    mean, std = normalize.fit(frames)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    if norm not in NORM_SCALES:
        raise ModelError(f"unknown normalisation {norm!r}", hint=f"use one of {', '.join(NORM_SCALES)}")
    if NORM_SCALES[norm]:
        scale = innovation_std(normalize.apply(frames, mean, std), starts, order)
        std = std * scale ** NORM_SCALES[norm]
    return TrainingData(normalize.apply(frames, mean, std), starts, mean, std, fps.pop(),
                        data_hash(datasets), [d.source for d in datasets])


def hidden_sequences(layer1: CRBMParams, data: TrainingData) -> tuple[np.ndarray, np.ndarray]:
    """Layer-1 hidden probabilities driven by the data, as layer-2 training data.

    Returns
    -------
    h1 : ndarray of shape (T', H1)
    starts : ndarray of int64, shape (S',)
    """
    parts = [layer1_hidden_history(layer1, s) for s in data.sequences() if len(s) > layer1.order]
    lengths = np.array([len(p) for p in parts])
    return np.concatenate(parts), np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)


def _seeds(seed: int, n: int) -> list[int]:
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]


def seed_history(data: TrainingData, n: int) -> np.ndarray:
    """First ``n`` frames (oldest first) of the first sequence longer than ``n``."""
    for s in data.sequences():
        if len(s) > n:
            return s[:n].copy()
    raise ModelError(f"no training sequence is longer than the {n} frames generation needs")


def train_stack(data: TrainingData, configs: list, seed: int, out: Path, prefix: str,
                resume: bool, progress: bool) -> tuple[list, list]:
    """Train layer 1 (Gaussian) and, if two configs, layer 2 (binary) on its hiddens.

    Returns the list of CRBMParams and the list of recon-error histories.
    """
    seeds = _seeds(seed, len(configs))
    layers, histories = [], []
    frames, starts, visible = data.frames_norm, data.sequence_starts, "gaussian"
    for i, config in enumerate(configs):
        name = f"{prefix}{i + 1}"
        params, hist = train_layer(frames, starts, visible, config, seeds[i], name,
                                   out / f"checkpoint-{name}.npz", resume, progress)
        layers.append(params)
        histories.append(hist)
        if i + 1 < len(configs):
            frames, starts = hidden_sequences(params, replace(data, frames_norm=frames,
                                                              sequence_starts=starts))
            visible = "binary"
    return layers, histories


def code_commit() -> str | None:
    """``git`` commit of the code that trains (``+dirty`` if files differ), None outside git."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def versions() -> dict:
    import scipy

    import vpigeon
    return {"vpigeon": vpigeon.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "python": platform.python_version()}


def build_model(data: TrainingData, layers: list, configs: list, histories: list,
                extra_meta: dict) -> CRBMModel:
    """Assemble a :class:`CRBMModel` with its model.json metadata."""
    layer2 = layers[1] if len(layers) > 1 else None
    need = layers[0].order + (layer2.order if layer2 is not None else 0)
    meta = {"fps": data.fps, "segments": ["body", "head", "left_foot", "right_foot"],
            "sigma": 1.0, "init_scale": configs[0].init_scale, "data_hash": data.data_hash,
            "sources": data.sources, "training_frames": int(len(data.frames_norm)),
            "hyperparameters": [c.as_dict() for c in configs],
            "epochs_done": [len(h) for h in histories],
            "recon_error_last": [h[-1] if h else None for h in histories],
            "versions": versions(), **extra_meta}
    return CRBMModel(layers[0], layer2, data.mean, data.std, seed_history(data, need), meta)


def train_baselines(data: TrainingData, configs: list, seed: int, out: Path, resume: bool,
                    progress: bool, ridge: float = 1e-3) -> None:
    """Train and save the static RBMs, AR(N) and the NN table under ``out/baselines``."""
    base = out / "baselines"
    base.mkdir(parents=True, exist_ok=True)
    static = [replace(c, order=0) for c in configs]
    layers, hist = train_stack(data, static, seed + 1, base, "rbm", resume, progress)
    rbm = build_model(data, layers, static, hist, {"kind": "rbm"})
    save_model(base / "rbm", rbm)
    ar = fit_ar(data.frames_norm, data.sequence_starts, configs[0].order, ridge)
    np.savez(base / "ar.npz", coef=ar.coef, intercept=ar.intercept, resid_cov=ar.resid_cov,
             ridge=ridge)
    np.savez(base / "nn.npz", frames=data.frames_norm)


@dataclass
class Baselines:
    rbm: CRBMModel
    ar: ARModel
    nn: NearestNeighbour


def load_baselines(model_dir: str | Path) -> Baselines:
    """Read what :func:`train_baselines` wrote; ModelError if it is missing."""
    base = Path(model_dir) / "baselines"
    if not (base / "ar.npz").is_file() or not (base / "nn.npz").is_file():
        raise ModelError(f"{base}: baselines not found",
                         hint="train with `vpigeon train` without --no-baselines")
    with np.load(base / "ar.npz") as f:
        ar = ARModel(f["coef"], f["intercept"], f["resid_cov"])
    with np.load(base / "nn.npz") as f:
        nn = NearestNeighbour(f["frames"])
    return Baselines(load_model(base / "rbm"), ar, nn)


def layer_configs(n_layers: int, base: TrainConfig, hidden2: int | None, order2: int | None,
                  epochs2: int | None, lr_A2: float | None = None, lr2: float | None = None) -> list:
    """TrainConfig per layer; layer 2 inherits what is not given."""
    if n_layers == 1:
        return [base]
    return [base, replace(base, hidden=hidden2 or base.hidden,
                          order=base.order if order2 is None else order2,
                          epochs=epochs2 or base.epochs,
                          lr_A=base.lr_A if lr_A2 is None else lr_A2,
                          lr=base.lr if lr2 is None else lr2)]
