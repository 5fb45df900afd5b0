"""One CD-k minibatch update, fused and in place (the trainer's fast path).

It computes exactly what :func:`model_export.training.cd_gradients` followed
by :func:`model_export.training.apply_update` compute (the tests check the
two against each other), but

- every intermediate lives in a :class:`Workspace` allocated once per layer
  (no page-faulting temporaries of the size of ``A`` and ``B``);
- the gradient products go straight into the momentum buffers with one BLAS
  ``gemm`` each (``vel = m vel + lr/n past^T d``: ``alpha``/``beta`` of gemm),
  and weight decay and the parameter step are ``axpy`` calls.

Measured on this machine (layer 2, 600/600, N = 12, minibatch 100,
float32, one BLAS thread): 90 ms per minibatch before (27 ms of it in the
update's temporaries), see docs/results.md ("Training speed").

Layout trick: the parameters are C-contiguous, so their transposes are
Fortran-contiguous and scipy's BLAS wrappers write into them in place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import blas
from scipy.special import expit

from model_export.params import CRBMParams


@dataclass
class Workspace:
    """Buffers of one layer's minibatch update, shapes for batch ``B``.

    Attributes
    ----------
    bv, v : ndarray of shape (B, V)
        Dynamic visible bias; the chain's visible state.
    bh, ph0, ph, h, u : ndarray of shape (B, H)
        Dynamic hidden bias, data and chain hidden probabilities, the
        binary sample and its uniforms.
    """

    bv: np.ndarray
    v: np.ndarray
    bh: np.ndarray
    ph0: np.ndarray
    ph: np.ndarray
    h: np.ndarray
    u: np.ndarray

    @classmethod
    def allocate(cls, batch: int, n_visible: int, n_hidden: int, dtype) -> "Workspace":
        vis = [np.zeros((batch, n_visible), dtype) for _ in range(2)]
        hid = [np.zeros((batch, n_hidden), dtype) for _ in range(5)]
        return cls(*vis, *hid)

    def rows(self, n: int) -> "Workspace":
        """The first ``n`` rows of every buffer (the last, shorter minibatch)."""
        return Workspace(*(getattr(self, f)[:n] for f in self.__dataclass_fields__))


def _blas(dtype):
    names = ("gemm", "axpy")
    return dict(zip(names, blas.get_blas_funcs(names, dtype=np.dtype(dtype))))


def _sample(p: np.ndarray, ws: Workspace, rng: np.random.Generator) -> np.ndarray:
    """Binary sample of ``p`` into ``ws.h`` (same random draws as ``crbm.sample_bernoulli``)."""
    u = ws.u[:p.shape[0]]
    rng.random(out=u, dtype=u.dtype)
    np.less(u, p, out=ws.h)
    return ws.h


def _chain(params: CRBMParams, v0: np.ndarray, k: int, ws: Workspace,
           rng: np.random.Generator) -> None:
    """CD-k chain: ``ws.ph0`` at the data, ``ws.v`` the k-th visible mean, ``ws.ph`` its hiddens."""
    W = params.W
    np.matmul(v0, W, out=ws.ph0)
    ws.ph0 += ws.bh
    expit(ws.ph0, out=ws.ph0)
    h = _sample(ws.ph0, ws, rng)
    for step in range(k):
        np.matmul(h, W.T, out=ws.v)
        ws.v += ws.bv
        if params.visible != "gaussian":
            expit(ws.v, out=ws.v)
        np.matmul(ws.v, W, out=ws.ph)
        ws.ph += ws.bh
        expit(ws.ph, out=ws.ph)
        if step < k - 1:
            h = _sample(ws.ph, ws, rng)


def _momentum_gemm(gemm, alpha: float, left: np.ndarray, right: np.ndarray, beta: float,
                   vel: np.ndarray) -> None:
    """``vel = beta * vel + alpha * left^T @ right`` in place; left (B, P), right (B, Q), vel (P, Q)."""
    # vel^T (Q, P) is Fortran-contiguous: vel^T = beta vel^T + alpha right^T left
    gemm(alpha, right.T, left.T, beta=beta, c=vel.T, trans_b=1, overwrite_c=1)


def cd_update(params: CRBMParams, velocity: dict, v0: np.ndarray, past: np.ndarray, k: int,
              rng: np.random.Generator, rates: dict, momentum: float, weight_decay: float,
              ws: Workspace) -> float:
    """One CD-k update of ``params`` and ``velocity`` in place; returns the recon error.

    Parameters
    ----------
    params : CRBMParams
        C-contiguous arrays of the working dtype.
    velocity : dict of str -> ndarray
        Momentum buffers, C-contiguous, shapes as the parameters.
    v0 : ndarray of shape (B, V)
    past : ndarray of shape (B, N * V), C-contiguous
    k : int
    rates : dict
        Learning rate per parameter key (``W``, ``A``, ``B``, ``b_v``, ``b_h``).
    momentum, weight_decay : float
        Weight decay applies to W, A and B.
    ws : Workspace
        With at least B rows.

    Returns
    -------
    recon_error : float
        Mean over frames of ``||v0 - v_k||^2``.
    """
    f = _blas(v0.dtype)
    n = v0.shape[0]
    ws = ws.rows(n) if ws.bv.shape[0] != n else ws
    order = params.order
    if order:
        np.matmul(past, params.A, out=ws.bv)
        np.matmul(past, params.B, out=ws.bh)
        ws.bv += params.b_v
        ws.bh += params.b_h
    else:
        ws.bv[:] = params.b_v
        ws.bh[:] = params.b_h
    _chain(params, v0, k, ws, rng)
    # positive minus negative statistics (the ascent direction)
    _momentum_gemm(f["gemm"], rates["W"] / n, v0, ws.ph0, momentum, velocity["W"])
    _momentum_gemm(f["gemm"], -rates["W"] / n, ws.v, ws.ph, 1.0, velocity["W"])
    dv = np.subtract(v0, ws.v, out=ws.bv)           # bv no longer needed
    dh = np.subtract(ws.ph0, ws.ph, out=ws.bh)
    recon = float(np.einsum("ij,ij->", dv, dv, dtype=np.float64) / n)
    if order:
        _momentum_gemm(f["gemm"], rates["A"] / n, past, dv, momentum, velocity["A"])
        _momentum_gemm(f["gemm"], rates["B"] / n, past, dh, momentum, velocity["B"])
    for key, d in (("b_v", dv), ("b_h", dh)):
        vel = velocity[key]
        vel *= momentum
        vel += (rates[key] / n) * d.sum(axis=0)
    for key in ("W", "A", "B"):
        theta, vel = getattr(params, key), velocity[key]
        if theta.size:
            f["axpy"](theta.ravel(), vel.ravel(), a=-rates[key] * weight_decay)
    for key in ("W", "A", "B", "b_v", "b_h"):
        theta = getattr(params, key)
        if theta.size:
            f["axpy"](velocity[key].ravel(), theta.ravel(), a=1.0)
    return recon
