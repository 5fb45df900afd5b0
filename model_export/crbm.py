"""The (C)RBM math, written once for every model in this package.

Gaussian visibles have sigma fixed to 1. Shapes use ``B`` for the batch
(frames), ``V`` visibles, ``H`` hiddens, ``N`` the order; ``past`` is
``(B, N * V)`` with lag 1 first. A static RBM is the order-0 case.

Energy (Eq. 1 with sigma = 1), given dynamic biases ``bv``, ``bh``::

    gaussian:  E(v, h) = 0.5 ||v - bv||^2 - h . bh - v W h
    binary:    E(v, h) = -v . bv - h . bh - v W h

Free energy (Eq. 2), hiddens summed out::

    gaussian:  F(v) = 0.5 ||v - bv||^2 - sum_j softplus(v W + bh)_j
    binary:    F(v) = -v . bv - sum_j softplus(v W + bh)_j
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit

from model_export.params import CRBMParams


def sig(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Logistic sigmoid ``1 / (1 + exp(-x))``, stable for any finite x."""
    return expit(x, out=out) if out is not None else expit(x)


def softplus(x: np.ndarray) -> np.ndarray:
    """``log(1 + exp(x))`` without overflow (``logaddexp(0, x)``)."""
    return np.logaddexp(0.0, x)


def past_matrix(frames: np.ndarray, index: np.ndarray, order: int) -> np.ndarray:
    """Gather the lag-1-first past vectors of some frames.

    Parameters
    ----------
    frames : ndarray of shape (T, V)
    index : ndarray of int, shape (B,)
        Frame indices t; each needs ``t - order >= 0`` within its sequence.
    order : int
        N.

    Returns
    -------
    past : ndarray of shape (B, N * V)
        Row b is ``concat(frames[t-1], ..., frames[t-N])``.
    """
    lags = np.arange(1, order + 1)
    return frames[index[:, None] - lags[None, :]].reshape(len(index), -1)


def dynamic_biases(params: CRBMParams, past: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Visible and hidden biases given the past.

    Parameters
    ----------
    params : CRBMParams
    past : ndarray of shape (B, N * V)

    Returns
    -------
    bv : ndarray of shape (B, V)
    bh : ndarray of shape (B, H)
    """
    if params.order == 0:
        B = past.shape[0]
        return (np.broadcast_to(params.b_v, (B, params.n_visible)).copy(),
                np.broadcast_to(params.b_h, (B, params.n_hidden)).copy())
    return params.b_v + past @ params.A, params.b_h + past @ params.B


def hidden_probs(params: CRBMParams, v: np.ndarray, bh: np.ndarray) -> np.ndarray:
    """p(h_j = 1 | v), shape (B, H), for ``v`` (B, V) and ``bh`` (B, H)."""
    return sig(v @ params.W + bh)


def visible_mean(params: CRBMParams, h: np.ndarray, bv: np.ndarray) -> np.ndarray:
    """E[v | h], shape (B, V): ``h W^T + bv`` (Gaussian) or its sigmoid (binary)."""
    act = h @ params.W.T + bv
    return act if params.visible == "gaussian" else sig(act)


def sample_bernoulli(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Binary sample of probabilities ``p`` (any shape), same dtype as p."""
    return (rng.random(p.shape, dtype=p.dtype if p.dtype == np.float32 else np.float64) < p
            ).astype(p.dtype)


def free_energy(params: CRBMParams, v: np.ndarray, bv: np.ndarray, bh: np.ndarray) -> np.ndarray:
    """Free energy F(v) per frame, shape (B,) (module docstring, Eq. 2).

    Parameters
    ----------
    v, bv : ndarray of shape (B, V)
    bh : ndarray of shape (B, H)
    """
    hidden_term = softplus(v @ params.W + bh).sum(axis=1)
    if params.visible == "gaussian":
        return 0.5 * ((v - bv) ** 2).sum(axis=1) - hidden_term
    return -(v * bv).sum(axis=1) - hidden_term


def free_energy_grad_v(params: CRBMParams, v: np.ndarray, bv: np.ndarray,
                       bh: np.ndarray) -> np.ndarray:
    """dF/dv, shape (B, V): ``(v - bv) - sig(v W + bh) W^T`` (Gaussian)."""
    ph = hidden_probs(params, v, bh)
    visible_term = (v - bv) if params.visible == "gaussian" else -bv
    return visible_term - ph @ params.W.T


def free_energy_param_grads(params: CRBMParams, v: np.ndarray, past: np.ndarray,
                            bv: np.ndarray, bh: np.ndarray) -> dict[str, np.ndarray]:
    """Gradient of the batch-mean free energy with respect to every parameter.

    Parameters
    ----------
    v : ndarray of shape (B, V)
    past : ndarray of shape (B, N * V)
    bv, bh : dynamic biases from :func:`dynamic_biases` for this ``past``.

    Returns
    -------
    grads : dict
        ``W`` (V, H), ``A`` (N*V, V), ``B`` (N*V, H), ``b_v`` (V,), ``b_h`` (H,)
        of ``mean_b F(v_b)``. CD's update is ``grads(negative) - grads(positive)``.
    """
    n = v.shape[0]
    ph = hidden_probs(params, v, bh)
    dbv = (bv - v) if params.visible == "gaussian" else -v       # dF/dbv, (B, V)
    dbh = -ph                                                     # dF/dbh, (B, H)
    return {
        "W": -(v.T @ ph) / n,
        "A": past.T @ dbv / n,
        "B": past.T @ dbh / n,
        "b_v": dbv.mean(axis=0),
        "b_h": dbh.mean(axis=0),
    }


def free_energy_grad_difference(params: CRBMParams, v_data: np.ndarray, ph_data: np.ndarray,
                                v_model: np.ndarray, ph_model: np.ndarray,
                                past: np.ndarray) -> dict[str, np.ndarray]:
    """``grads F(v_model) - grads F(v_data)`` (batch means) in one pass.

    Equal to the difference of two :func:`free_energy_param_grads` calls, but
    the products with ``past`` are taken once (they dominate the cost).

    Parameters
    ----------
    v_data, v_model : ndarray of shape (B, V)
    ph_data, ph_model : ndarray of shape (B, H)
        ``hidden_probs`` of each.
    past : ndarray of shape (B, N * V)

    Returns
    -------
    grads : dict, shapes as the parameters
    """
    n = v_data.shape[0]
    dv = v_data - v_model          # dF/dbv(model) - dF/dbv(data), both unit types
    dh = ph_data - ph_model        # dF/dbh(model) - dF/dbh(data)
    return {
        "W": (v_data.T @ ph_data - v_model.T @ ph_model) / n,
        "A": past.T @ dv / n,
        "B": past.T @ dh / n,
        "b_v": dv.mean(axis=0),
        "b_h": dh.mean(axis=0),
    }
