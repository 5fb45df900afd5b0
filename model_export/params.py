"""Parameter containers of (C)RBM models and the model directory format.

A model directory holds ``model.npz`` (float64 arrays, keys below) and
``model.json`` (metadata), as fixed in docs/ARCHITECTURE.md ("Model files").

Past vectors are ordered **lag 1 first**:
``past = concat(v[t-1], v[t-2], ..., v[t-N])`` of length ``N * V``.
A static RBM is a CRBM of order 0 (``A`` and ``B`` have zero rows), so one
set of helpers serves every model in this package.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vpigeon.errors import ModelError

_LAYER_KEYS = ("W", "A", "B", "b_v", "b_h")
MODEL_FORMAT = "vpigeon-crbm"
MODEL_VERSION = 1


@dataclass
class CRBMParams:
    """Parameters of one (C)RBM layer.

    Attributes
    ----------
    W : ndarray of shape (V, H)
        Visible-hidden weights.
    A : ndarray of shape (N * V, V)
        Past -> visible (autoregressive) weights, lag 1 first.
    B : ndarray of shape (N * V, H)
        Past -> hidden weights, lag 1 first.
    b_v : ndarray of shape (V,)
        Static visible bias.
    b_h : ndarray of shape (H,)
        Static hidden bias.
    visible : {"gaussian", "binary"}
        Visible unit type (Gaussian units have sigma fixed to 1).
    """

    W: np.ndarray
    A: np.ndarray
    B: np.ndarray
    b_v: np.ndarray
    b_h: np.ndarray
    visible: str = "gaussian"

    @property
    def n_visible(self) -> int:
        return self.W.shape[0]

    @property
    def n_hidden(self) -> int:
        return self.W.shape[1]

    @property
    def order(self) -> int:
        """Number of past frames N the layer is conditioned on."""
        return self.A.shape[0] // self.n_visible

    def arrays(self) -> dict[str, np.ndarray]:
        """The five arrays by key (views, not copies)."""
        return {k: getattr(self, k) for k in _LAYER_KEYS}

    def copy(self) -> "CRBMParams":
        return CRBMParams(**{k: v.copy() for k, v in self.arrays().items()}, visible=self.visible)

    def astype(self, dtype) -> "CRBMParams":
        return CRBMParams(**{k: v.astype(dtype) for k, v in self.arrays().items()}, visible=self.visible)

    def check_shapes(self, name: str = "layer") -> None:
        """Raise :class:`ModelError` if the arrays do not fit together."""
        V, H = self.W.shape
        nv = self.A.shape[0]
        expected = {"A": (nv, V), "B": (nv, H), "b_v": (V,), "b_h": (H,)}
        if nv % max(V, 1):
            raise ModelError(f"{name}.A has {nv} rows, not a multiple of V={V}")
        for key, shape in expected.items():
            if getattr(self, key).shape != shape:
                raise ModelError(f"{name}.{key} has shape {getattr(self, key).shape}, expected {shape}")


def init_params(n_visible: int, n_hidden: int, order: int, rng: np.random.Generator,
                visible: str = "gaussian", scale: float = 0.01,
                hidden_bias: float = 0.0) -> CRBMParams:
    """Initialise every weight and bias as ``scale * N(0, 1)`` (Taylor et al.).

    The hidden biases are ``hidden_bias + scale * N(0, 1)``; the original
    CRBM code (``gaussiancrbm.m``) starts them at -1 (the trainer's default,
    ``TrainConfig.hidden_bias_init``).

    Parameters
    ----------
    n_visible, n_hidden, order : int
        V, H and N.
    rng : numpy.random.Generator
    visible : {"gaussian", "binary"}
    scale : float
        Standard deviation of the initial values (0.01).
    hidden_bias : float
        Mean of the initial hidden biases (0).
    """
    V, H, nv = n_visible, n_hidden, order * n_visible
    draw = lambda *shape: scale * rng.standard_normal(shape)  # noqa: E731
    return CRBMParams(W=draw(V, H), A=draw(nv, V), B=draw(nv, H), b_v=draw(V),
                      b_h=hidden_bias + draw(H), visible=visible)


@dataclass
class CRBMModel:
    """A trained 1- or 2-layer model, with its normalisation and seed history.

    Attributes
    ----------
    layer1 : CRBMParams
        Gaussian-binary layer, V = 24 visibles, H1 hidden, order N.
    layer2 : CRBMParams or None
        Binary-binary layer on layer-1 hidden probabilities: H1 visibles,
        H2 hidden, order N2.
    norm_mean, norm_std : ndarray of shape (V,)
        ``frames_norm = (frames - mean) / std``.
    seed_history : ndarray of shape (N2 + N, V)
        Normalised training frames, **oldest first**, to start generation.
    meta : dict
        Contents of model.json (order, hidden sizes, sigma, fps, ...).
    """

    layer1: CRBMParams
    layer2: CRBMParams | None
    norm_mean: np.ndarray
    norm_std: np.ndarray
    seed_history: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def n_layers(self) -> int:
        return 1 if self.layer2 is None else 2

    @property
    def history_frames(self) -> int:
        """Frames of history generation needs: N (+ N2 for 2 layers)."""
        return self.layer1.order + (0 if self.layer2 is None else self.layer2.order)

    @property
    def init_scale(self) -> float:
        return float(self.meta.get("init_scale", 0.01))

    def normalise(self, frames: np.ndarray) -> np.ndarray:
        """(T, V) representation -> (T, V) normalised."""
        return (frames - self.norm_mean) / self.norm_std

    def denormalise(self, frames_norm: np.ndarray) -> np.ndarray:
        """(T, V) normalised -> (T, V) representation (mm / rad)."""
        return frames_norm * self.norm_std + self.norm_mean


def model_arrays(model: CRBMModel) -> dict[str, np.ndarray]:
    """All arrays of ``model`` under their model.npz keys, as float64."""
    out = {f"layer1.{k}": v for k, v in model.layer1.arrays().items()}
    if model.layer2 is not None:
        out.update({f"layer2.{k}": v for k, v in model.layer2.arrays().items()})
    out.update({"norm.mean": model.norm_mean, "norm.std": model.norm_std,
                "seed_history": model.seed_history})
    return {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}


def save_model(directory: str | Path, model: CRBMModel) -> Path:
    """Write ``model.npz`` and ``model.json`` into ``directory`` (created).

    The npz is written to a temporary name and renamed, so a crash never
    leaves a half-written model.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    meta = dict(model.meta)
    meta.update(format=MODEL_FORMAT, version=MODEL_VERSION, layers=model.n_layers,
                order=model.layer1.order, hidden=[model.layer1.n_hidden]
                + ([] if model.layer2 is None else [model.layer2.n_hidden]),
                order2=None if model.layer2 is None else model.layer2.order,
                n_visible=model.layer1.n_visible)
    meta.setdefault("sigma", 1.0)
    meta.setdefault("init_scale", 0.01)
    tmp = directory / "model.tmp.npz"
    np.savez(tmp, **model_arrays(model))
    tmp.replace(directory / "model.npz")
    (directory / "model.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    model.meta = meta
    return directory


def _layer_from(arrays, prefix: str, visible: str, path: Path) -> CRBMParams:
    try:
        layer = CRBMParams(**{k: np.array(arrays[f"{prefix}.{k}"], dtype=np.float64)
                              for k in _LAYER_KEYS}, visible=visible)
    except KeyError as exc:
        raise ModelError(f"{path}: key {exc.args[0]!r} is missing") from None
    layer.check_shapes(f"{path}: {prefix}")
    return layer


def load_model(directory: str | Path) -> CRBMModel:
    """Read a model directory written by :func:`save_model`.

    Raises
    ------
    ModelError
        If a file or key is missing or shapes do not fit.
    """
    directory = Path(directory)
    npz_path, json_path = directory / "model.npz", directory / "model.json"
    for p in (npz_path, json_path):
        if not p.is_file():
            raise ModelError(f"model file {p} not found",
                             hint="train a model with `vpigeon train --out DIR` first")
    try:
        meta = json.loads(json_path.read_text())
    except json.JSONDecodeError as exc:
        raise ModelError(f"{json_path}: not valid JSON ({exc})") from None
    with np.load(npz_path) as arrays:
        layer1 = _layer_from(arrays, "layer1", "gaussian", npz_path)
        layer2 = (_layer_from(arrays, "layer2", "binary", npz_path)
                  if "layer2.W" in arrays.files else None)
        try:
            mean, std, seed = (np.array(arrays[k], dtype=np.float64)
                               for k in ("norm.mean", "norm.std", "seed_history"))
        except KeyError as exc:
            raise ModelError(f"{npz_path}: key {exc.args[0]!r} is missing") from None
    model = CRBMModel(layer1, layer2, mean, std, seed, meta)
    if layer2 is not None and layer2.n_visible != layer1.n_hidden:
        raise ModelError(f"{npz_path}: layer2.W has {layer2.n_visible} rows, layer1 has "
                         f"{layer1.n_hidden} hidden units")
    if seed.shape != (model.history_frames, layer1.n_visible):
        raise ModelError(f"{npz_path}: seed_history has shape {seed.shape}, expected "
                         f"{(model.history_frames, layer1.n_visible)}")
    return model
