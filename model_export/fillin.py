"""Fill-in of missing dims (any mask) with every model of the evaluation.

Every method implements :class:`FillInMethod`: ``prepare(window)`` computes
what depends only on past frames (dynamic biases, layer-1 hidden history),
``fill(context, v_partial, known, rng)`` completes the current frames. The
window is ``(B, history, V)`` normalised frames in **time order** (last row =
previous frame). Batches run in one BLAS call per Gibbs step.

Methods:

- :class:`FreeEnergyFill` (1-layer CRBM, Eq. 2): minimise the free energy over
  the missing dims by conjugate gradient (``scipy.optimize.minimize``,
  ``method="CG"``), from the previous frame. The free energies of the batch
  are independent, so their sum is minimised in one call.
- :class:`GibbsFill1` (1-layer CRBM or static RBM): missing dims start at
  the previous frame and are resampled from ``h W^T + bv`` on alternating
  Gibbs steps (known dims clamped), then a mean-field step.
- :class:`GibbsFill2` (2-layer CRBM or 2-layer RBM): alternating Gibbs in the
  top two layers; the input to hidden layer 1 is the blend
  ``alpha * (h2 W2^T + bv2) + (1 - alpha) * (v W1 + bh1)`` of top-down and
  bottom-up input; missing dims are replaced by the down-pass. ``alpha = 1``
  is the paper's first method (generate, replace only missing dims).
- :class:`ARFill`, :class:`NNFill`: the baselines of
  :mod:`model_export.baselines`.
- :class:`LastFill`: copy the missing dims from the previous frame (the
  trivial baseline every model has to beat).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy.optimize import minimize

from model_export.baselines import ARModel, NearestNeighbour
from model_export.crbm import (dynamic_biases, free_energy, free_energy_grad_v, hidden_probs,
                               sig)
from model_export.inference import DEFAULT_GIBBS
from model_export.params import CRBMModel, CRBMParams


class FillInMethod(Protocol):
    name: str
    history: int          # frames of window needed
    stochastic: bool

    def prepare(self, window: np.ndarray) -> object: ...

    def fill(self, context: object, v_partial: np.ndarray, known: np.ndarray,
             rng: np.random.Generator) -> np.ndarray: ...


def past_of(window: np.ndarray, order: int) -> np.ndarray:
    """Lag-1-first past vectors ``(B, order * V)`` of a time-ordered window (B, T, V)."""
    B = window.shape[0]
    if order == 0:
        return np.zeros((B, 0), dtype=window.dtype)
    return window[:, ::-1][:, :order].reshape(B, -1)


def _start(window: np.ndarray, v_partial: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Known dims from ``v_partial``, missing dims from the previous frame; (B, V)."""
    return np.where(known, v_partial, window[:, -1])


def free_energy_fill(layer: CRBMParams, bv: np.ndarray, bh: np.ndarray, v_start: np.ndarray,
                     known: np.ndarray, gtol: float = 1e-6, maxiter: int = 2000) -> np.ndarray:
    """Minimise ``sum_b F(v_b)`` over the missing dims by CG.

    Parameters
    ----------
    layer : CRBMParams
    bv, bh : ndarray of shapes (B, V), (B, H)
        Dynamic biases of the frames.
    v_start : ndarray of shape (B, V)
        Known dims fixed, missing dims at their starting values.
    known : ndarray of bool, shape (V,)

    Returns
    -------
    v : ndarray of shape (B, V)
    """
    missing = ~np.asarray(known, bool)
    v = np.array(v_start, dtype=np.float64)
    shape = v[:, missing].shape

    def objective(x):
        v[:, missing] = x.reshape(shape)
        f = free_energy(layer, v, bv, bh).sum()
        g = free_energy_grad_v(layer, v, bv, bh)[:, missing]
        return f, g.ravel()

    result = minimize(objective, v[:, missing].ravel(), jac=True, method="CG",
                      options={"gtol": gtol, "maxiter": maxiter})
    v[:, missing] = result.x.reshape(shape)
    return v


class FreeEnergyFill:
    """1-layer CRBM fill-in by free-energy minimisation (deterministic)."""

    stochastic = False

    def __init__(self, layer: CRBMParams, name: str = "crbm1_fe", gtol: float = 1e-6):
        self.layer, self.name, self.gtol = layer, name, gtol
        self.history = max(layer.order, 1)

    def prepare(self, window):
        return dynamic_biases(self.layer, past_of(window, self.layer.order)), window[:, -1]

    def fill(self, context, v_partial, known, rng=None):
        (bv, bh), previous = context
        start = np.where(known, v_partial, previous)
        return free_energy_fill(self.layer, bv, bh, start, known, self.gtol)


class GibbsFill1:
    """1-layer (C)RBM Gibbs fill-in (stochastic)."""

    stochastic = True

    def __init__(self, layer: CRBMParams, name: str = "crbm1_gibbs", gibbs: int = DEFAULT_GIBBS):
        self.layer, self.name, self.gibbs = layer, name, gibbs
        self.history = max(layer.order, 1)

    def prepare(self, window):
        return dynamic_biases(self.layer, past_of(window, self.layer.order)), window[:, -1]

    def fill(self, context, v_partial, known, rng):
        (bv, bh), previous = context
        L, missing = self.layer, ~known
        v = np.where(known, v_partial, previous)
        for _ in range(self.gibbs):
            h = (rng.random(bh.shape) < hidden_probs(L, v, bh)).astype(v.dtype)
            v[:, missing] = (h @ L.W.T + bv)[:, missing]
        v[:, missing] = (hidden_probs(L, v, bh) @ L.W.T + bv)[:, missing]
        return v


class GibbsFill2:
    """2-layer Gibbs fill-in with a blend ``alpha`` of top-down and bottom-up input."""

    stochastic = True

    def __init__(self, model: CRBMModel, name: str = "crbm2_gibbs", alpha: float = 0.5,
                 gibbs: int = DEFAULT_GIBBS):
        self.model, self.name, self.alpha, self.gibbs = model, name, alpha, gibbs
        self.history = max(model.history_frames, 1)

    def prepare(self, window):
        l1, l2 = self.model.layer1, self.model.layer2
        N, N2 = l1.order, l2.order
        bv1, bh1 = dynamic_biases(l1, past_of(window, N))
        B, T, V = window.shape
        # layer-1 hidden probabilities of the N2 past frames, lag 1 first: (B, N2 * H1)
        lagged = [window[:, : T - lag + 1] for lag in range(1, N2 + 1)]
        h1_past = np.concatenate([self._h1_of_last(w) for w in lagged], axis=1) if N2 else \
            np.zeros((B, 0))
        bv2, bh2 = dynamic_biases(l2, h1_past)
        return bv1, bh1, bv2, bh2, window[:, -1]

    def _h1_of_last(self, window):
        """Bottom-up layer-1 probabilities of the last frame of each window, (B, H1)."""
        l1 = self.model.layer1
        _, bh = dynamic_biases(l1, past_of(window[:, :-1], l1.order))
        return hidden_probs(l1, window[:, -1], bh)

    def fill(self, context, v_partial, known, rng):
        bv1, bh1, bv2, bh2, previous = context
        l1, l2, a, missing = self.model.layer1, self.model.layer2, self.alpha, ~known
        v = np.where(known, v_partial, previous)
        h1 = hidden_probs(l1, v, bh1)
        for _ in range(self.gibbs):
            h2 = (rng.random(bh2.shape) < hidden_probs(l2, h1, bh2)).astype(v.dtype)
            h1 = sig(a * (h2 @ l2.W.T + bv2) + (1 - a) * (v @ l1.W + bh1))
            v[:, missing] = (h1 @ l1.W.T + bv1)[:, missing]
        p2 = hidden_probs(l2, h1, bh2)
        h1 = sig(a * (p2 @ l2.W.T + bv2) + (1 - a) * (v @ l1.W + bh1))
        v[:, missing] = (h1 @ l1.W.T + bv1)[:, missing]
        return v


class ARFill:
    """AR(N): Gaussian conditional of the missing dims (deterministic)."""

    stochastic = False

    def __init__(self, ar: ARModel, name: str = "ar"):
        self.ar, self.name, self.history = ar, name, ar.order

    def prepare(self, window):
        return past_of(window, self.ar.order)

    def fill(self, context, v_partial, known, rng=None):
        return self.ar.fill_in(context, v_partial, known)


class LastFill:
    """Copy-last-frame baseline: missing dims keep the previous frame's values (deterministic)."""

    stochastic = False
    history = 1

    def __init__(self, name: str = "last"):
        self.name = name

    def prepare(self, window):
        return window[:, -1]

    def fill(self, context, v_partial, known, rng=None):
        return np.where(known, v_partial, context)


class NNFill:
    """Nearest neighbour on the known dims (deterministic, no history)."""

    stochastic = False
    history = 0

    def __init__(self, nn: NearestNeighbour, name: str = "nn"):
        self.nn, self.name = nn, name

    def prepare(self, window):
        return None

    def fill(self, context, v_partial, known, rng=None):
        return self.nn.fill_in(v_partial, known)


def fill_in_free_energy_frame(layer: CRBMParams, v_past: np.ndarray, v_partial: np.ndarray,
                              known: np.ndarray) -> np.ndarray:
    """Single-frame FE fill-in in the ARCHITECTURE signature.

    Parameters
    ----------
    v_past : ndarray of shape (N, V), lag 1 first
    v_partial : ndarray of shape (V,)
    known : ndarray of shape (V,), 1.0 known / 0.0 missing (or bool)

    Returns
    -------
    v : ndarray of shape (V,)
    """
    known = np.asarray(known) > 0.5
    past = v_past.reshape(1, -1)
    bv, bh = dynamic_biases(layer, past)
    start = np.where(known, v_partial, v_past[0])[None]
    return free_energy_fill(layer, bv, bh, start, known)[0]
