"""Generation with 1- and 2-layer CRBMs: the numpy reference of the ONNX graphs.

The two step functions are written exactly as docs/ARCHITECTURE.md ("One
generation / fill-in step") fixes them; noise enters only as inputs, so the
ONNX graphs built from them can be checked to 1e-4. The loops
(:func:`generate_1layer`, :func:`generate_2layer`) draw that noise from a
``numpy.random.Generator`` and run for any length.

Conventions: ``v_past`` is ``(N, V)`` **lag 1 first** (row 0 is the previous
frame); ``h1_past`` is ``(N2, H1)`` lag 1 first; a model's ``seed_history``
is ``(N2 + N, V)`` in time order (oldest first). All frames are normalised.
"""

from __future__ import annotations

import numpy as np
from tqdm.auto import tqdm

from model_export.crbm import dynamic_biases, hidden_probs, past_matrix, sig
from model_export.params import (CRBMModel, CRBMParams, init_params, load_model,  # noqa: F401
                                 save_model)
from vpigeon.errors import ModelError

__all__ = ["CRBMModel", "CRBMParams", "init_params", "load_model", "save_model",
           "generate_step_1layer", "generate_step_2layer", "generate_1layer",
           "generate_2layer", "generate", "generate_batch", "generation_final",
           "layer1_hidden_history", "DEFAULT_GIBBS", "GENERATION_FINALS"]

#: how a 2-layer generation step ends its Gibbs chain (generate_step_2layer)
GENERATION_FINALS = ("mean", "sample")

#: Gibbs iterations per generated frame (Taylor et al.)
DEFAULT_GIBBS = 30


def _layer1(params) -> CRBMParams:
    return params.layer1 if hasattr(params, "layer1") else params


def generate_step_1layer(params, v_past: np.ndarray, u: np.ndarray, z: np.ndarray,
                         init_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """One 1-layer generation step.

    Parameters
    ----------
    params : CRBMParams or CRBMModel
        Layer 1 (a model's ``layer1`` is used).
    v_past : ndarray of shape (N, V)
        Past normalised frames, lag 1 first.
    u : ndarray of shape (K, H)
        Uniforms in [0, 1) for the K Gibbs iterations.
    z : ndarray of shape (V,)
        Standard normals for the initial state ``v_past[0] + init_scale * z``.
    init_scale : float

    Returns
    -------
    v : ndarray of shape (V,)
        Generated normalised frame (mean-field).
    p : ndarray of shape (H,)
        Hidden probabilities of the final mean-field step.
    """
    layer = _layer1(params)
    past = v_past.ravel()
    bv = layer.b_v + past @ layer.A
    bh = layer.b_h + past @ layer.B
    v = v_past[0] + init_scale * z
    for k in range(u.shape[0]):
        p = sig(v @ layer.W + bh)
        h = (u[k] < p).astype(v.dtype)
        v = h @ layer.W.T + bv
    p = sig(v @ layer.W + bh)
    v = p @ layer.W.T + bv
    return v, p


def generate_step_2layer(params: CRBMModel, v_past: np.ndarray, h1_past: np.ndarray,
                         u: np.ndarray, final: str = "mean") -> tuple[np.ndarray, np.ndarray]:
    """One 2-layer generation step: Gibbs in the top two layers, one down-pass.

    ``final="mean"`` (the original code) ends the Gibbs chain with a
    mean-field step ``h1 = sig(sig(h1 W2 + bh2) W2^T + bv2)``; ``"sample"``
    keeps the last Gibbs state ``h1 = sig(h2_K W2^T + bv2)``, so the
    top-layer noise reaches the frame (docs/results.md measures both).

    Parameters
    ----------
    params : CRBMModel
        With ``layer1`` (V -> H1, order N) and ``layer2`` (H1 -> H2, order N2).
    v_past : ndarray of shape (N, V)
        Past normalised frames, lag 1 first.
    h1_past : ndarray of shape (N2, H1)
        Layer-1 hidden probabilities of past frames, lag 1 first.
    u : ndarray of shape (K, H2)
        Uniforms in [0, 1).
    final : {"mean", "sample"}

    Returns
    -------
    v : ndarray of shape (V,)
        Generated normalised frame.
    h1 : ndarray of shape (H1,)
        Layer-1 hidden probabilities; push onto ``h1_past``.
    """
    l1, l2 = params.layer1, params.layer2
    hpast = h1_past.ravel()
    bv2 = l2.b_v + hpast @ l2.A
    bh2 = l2.b_h + hpast @ l2.B
    h1 = h1_past[0]
    for k in range(u.shape[0]):
        p2 = sig(h1 @ l2.W + bh2)
        h2 = (u[k] < p2).astype(h1.dtype)
        h1 = sig(h2 @ l2.W.T + bv2)
    if final == "mean":
        p2 = sig(h1 @ l2.W + bh2)
        h1 = sig(p2 @ l2.W.T + bv2)
    v = h1 @ l1.W.T + l1.b_v + v_past.ravel() @ l1.A
    return v, h1


def layer1_hidden_history(layer1: CRBMParams, frames: np.ndarray) -> np.ndarray:
    """Layer-1 hidden probabilities driven by data, for every frame that has N past.

    Parameters
    ----------
    layer1 : CRBMParams
    frames : ndarray of shape (T, V)
        Normalised frames of one sequence, time order.

    Returns
    -------
    h1 : ndarray of shape (T - N, H1)
        Row i belongs to frame ``i + N``.
    """
    N = layer1.order
    index = np.arange(N, frames.shape[0])
    past = past_matrix(frames, index, N)
    _, bh = dynamic_biases(layer1, past)
    return hidden_probs(layer1, frames[index], bh)


def _check_seed(history: np.ndarray, needed: int, V: int) -> np.ndarray:
    history = np.asarray(history, dtype=np.float64)
    if history.ndim != 2 or history.shape[1] != V or history.shape[0] < needed:
        raise ModelError(f"seed history has shape {history.shape}; generation needs at "
                         f"least ({needed}, {V}) normalised frames, oldest first")
    return history[-needed:]


def generate_1layer(params, n_frames: int, seed_history: np.ndarray, rng: np.random.Generator,
                    gibbs: int = DEFAULT_GIBBS, init_scale: float = 0.01) -> np.ndarray:
    """Generate ``n_frames`` normalised frames with layer 1 alone.

    Parameters
    ----------
    params : CRBMParams or CRBMModel
    n_frames : int
    seed_history : ndarray of shape (>= N, V)
        Time order, oldest first; the last N rows are used.
    rng : numpy.random.Generator
    gibbs : int
        K, Gibbs iterations per frame.

    Returns
    -------
    frames : ndarray of shape (n_frames, V)
    """
    layer = _layer1(params)
    N, V, H = layer.order, layer.n_visible, layer.n_hidden
    v_past = _check_seed(seed_history, N, V)[::-1].copy()     # lag 1 first
    out = np.empty((n_frames, V))
    for t in range(n_frames):
        v, _ = generate_step_1layer(layer, v_past, rng.random((gibbs, H)),
                                    rng.standard_normal(V), init_scale)
        out[t] = v
        v_past[1:] = v_past[:-1].copy()
        v_past[0] = v
    return out


def generation_final(model: CRBMModel) -> str:
    """The model's final Gibbs step: ``model.json`` ``generation.final``, else "mean"."""
    return str(model.meta.get("generation", {}).get("final", "mean"))


def generate_2layer(model: CRBMModel, n_frames: int, seed_history: np.ndarray,
                    rng: np.random.Generator, gibbs: int = DEFAULT_GIBBS) -> np.ndarray:
    """Generate ``n_frames`` normalised frames with a 2-layer model.

    Parameters
    ----------
    model : CRBMModel
        Two layers.
    seed_history : ndarray of shape (>= N2 + N, V)
        Time order, oldest first; layer-1 hidden probabilities of its last N2
        frames (driven by the data) start ``h1_past``.
    rng : numpy.random.Generator

    Returns
    -------
    frames : ndarray of shape (n_frames, V)
    """
    l1, l2 = model.layer1, model.layer2
    N, N2, V = l1.order, l2.order, l1.n_visible
    seed = _check_seed(seed_history, N + N2, V)
    h1_past = layer1_hidden_history(l1, seed)[::-1].copy()    # (N2, H1) lag 1 first
    v_past = seed[-N:][::-1].copy()
    out = np.empty((n_frames, V))
    for t in range(n_frames):
        v, h1 = generate_step_2layer(model, v_past, h1_past, rng.random((gibbs, l2.n_hidden)),
                                     generation_final(model))
        out[t] = v
        v_past[1:] = v_past[:-1].copy()
        v_past[0] = v
        h1_past[1:] = h1_past[:-1].copy()
        h1_past[0] = h1
    return out


def generate(model: CRBMModel, n_frames: int, rng: np.random.Generator,
             seed_history: np.ndarray | None = None, gibbs: int = DEFAULT_GIBBS) -> np.ndarray:
    """Generate with all of ``model``'s layers; returns (n_frames, V) normalised frames."""
    seed = model.seed_history if seed_history is None else seed_history
    if model.layer2 is None:
        return generate_1layer(model.layer1, n_frames, seed, rng, gibbs, model.init_scale)
    return generate_2layer(model, n_frames, seed, rng, gibbs)


def generate_batch(model: CRBMModel, n_frames: int, n_runs: int, rng: np.random.Generator,
                   gibbs: int = DEFAULT_GIBBS, seed_history: np.ndarray | None = None,
                   progress: bool = False) -> np.ndarray:
    """``n_runs`` independent generations at once, each as :func:`generate` computes it.

    The runs share the start (``seed_history``, default the model's) and differ
    only in their noise, drawn from ``rng`` for all runs together, so a run's
    frames depend on ``n_runs`` as well as on the seed. Batching makes every
    product a matrix product (the evaluation's realism section uses it).

    Returns
    -------
    frames : ndarray of shape (n_runs, n_frames, V)
        Normalised frames.
    """
    l1, l2 = model.layer1, model.layer2
    N, V = l1.order, l1.n_visible
    seed = _check_seed(model.seed_history if seed_history is None else seed_history,
                       model.history_frames, V)
    dtype = l1.W.dtype
    v_past = np.repeat(seed[-N:][::-1].reshape(1, -1), n_runs, axis=0).astype(dtype)  # (R, N*V)
    if l2 is not None:
        h1 = layer1_hidden_history(l1, seed.astype(dtype))[::-1].reshape(1, -1)  # (1, N2*H1)
        h_past = np.repeat(h1, n_runs, axis=0)
    out = np.empty((n_runs, n_frames, V))
    for t in tqdm(range(n_frames), desc="generate", unit="frame", disable=not progress,
                  dynamic_ncols=True, mininterval=1.0):
        if l2 is None:
            v = _batch_step_1layer(l1, v_past, rng, gibbs, model.init_scale)
        else:
            v, h = _batch_step_2layer(model, v_past, h_past, rng, gibbs, generation_final(model))
            h_past = np.concatenate([h, h_past[:, :-l1.n_hidden]], axis=1)
        out[:, t] = v
        v_past = np.concatenate([v, v_past[:, :-V]], axis=1)
    return out


def _batch_step_1layer(layer: CRBMParams, past: np.ndarray, rng, gibbs: int,
                       init_scale: float) -> np.ndarray:
    """:func:`generate_step_1layer` for a batch of pasts (R, N*V); returns v (R, V)."""
    bv, bh = layer.b_v + past @ layer.A, layer.b_h + past @ layer.B
    v = past[:, :layer.n_visible] + init_scale * rng.standard_normal(bv.shape, dtype=bv.dtype)
    for _ in range(gibbs):
        p = sig(v @ layer.W + bh)
        v = (rng.random(p.shape, dtype=p.dtype) < p).astype(p.dtype) @ layer.W.T + bv
    return sig(v @ layer.W + bh) @ layer.W.T + bv


def _batch_step_2layer(model: CRBMModel, v_past: np.ndarray, h_past: np.ndarray, rng,
                       gibbs: int, final: str = "mean") -> tuple[np.ndarray, np.ndarray]:
    """:func:`generate_step_2layer` for a batch: pasts (R, N*V), (R, N2*H1); returns v, h1."""
    l1, l2 = model.layer1, model.layer2
    bv2, bh2 = l2.b_v + h_past @ l2.A, l2.b_h + h_past @ l2.B
    h1 = h_past[:, :l1.n_hidden]
    for _ in range(gibbs):
        p2 = sig(h1 @ l2.W + bh2)
        h1 = sig((rng.random(p2.shape, dtype=p2.dtype) < p2).astype(p2.dtype) @ l2.W.T + bv2)
    if final == "mean":
        h1 = sig(sig(h1 @ l2.W + bh2) @ l2.W.T + bv2)
    return h1 @ l1.W.T + l1.b_v + v_past @ l1.A, h1
