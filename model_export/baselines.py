"""Baselines of the paper: AR(N) by regularised least squares and nearest neighbour.

The static RBM baselines are (C)RBMs of order 0 (see :mod:`model_export.params`)
and are trained by :mod:`model_export.training` like any other layer.

AR(N): ``v_t = c + past_t M + e_t`` with ``e_t ~ N(0, Sigma)``, ``past`` lag 1
first. ``M`` and ``c`` minimise ``||Y - [past, 1] [M; c]||^2 + ridge ||M||^2``
(the intercept is not penalised); ``Sigma`` is the residual covariance.
Fill-in takes the Gaussian conditional of the missing dims given the known
ones; generation samples ``e_t`` (documented in docs/report-schema.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial import cKDTree

from model_export.crbm import past_matrix
from model_export.training import valid_indices
from vpigeon.errors import ModelError


@dataclass
class ARModel:
    """AR(N) model on normalised frames.

    Attributes
    ----------
    coef : ndarray of shape (N * V, V)
    intercept : ndarray of shape (V,)
    resid_cov : ndarray of shape (V, V)
    """

    coef: np.ndarray
    intercept: np.ndarray
    resid_cov: np.ndarray

    @property
    def order(self) -> int:
        return self.coef.shape[0] // self.coef.shape[1]

    def predict(self, past: np.ndarray) -> np.ndarray:
        """Mean of the next frame, (B, V), for ``past`` (B, N * V)."""
        return past @ self.coef + self.intercept

    def fill_in(self, past: np.ndarray, v_partial: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Conditional mean of the missing dims given past and the known dims.

        Parameters
        ----------
        past : ndarray of shape (B, N * V)
        v_partial : ndarray of shape (B, V)
            Values on the known dims (others ignored).
        known : ndarray of bool, shape (V,)

        Returns
        -------
        v : ndarray of shape (B, V)
        """
        mu = self.predict(past)
        k, m = known, ~known
        S = self.resid_cov
        gain = S[np.ix_(m, k)] @ np.linalg.pinv(S[np.ix_(k, k)])     # (M, K)
        out = np.array(v_partial, dtype=np.float64)
        out[:, m] = mu[:, m] + (v_partial[:, k] - mu[:, k]) @ gain.T
        return out

    def generate(self, n_frames: int, seed_history: np.ndarray, rng: np.random.Generator,
                 noise: bool = True) -> np.ndarray:
        """Run the AR forward; ``seed_history`` (>= N, V) oldest first.

        Returns (n_frames, V) normalised frames. With ``noise`` the residual
        ``e_t ~ N(0, Sigma)`` is sampled each frame.
        """
        N, V = self.order, self.coef.shape[1]
        window = np.array(seed_history[-N:][::-1], dtype=np.float64)   # lag 1 first
        chol = np.linalg.cholesky(self.resid_cov + 1e-12 * np.eye(V))
        out = np.empty((n_frames, V))
        for t in range(n_frames):
            v = window.ravel() @ self.coef + self.intercept
            if noise:
                v += chol @ rng.standard_normal(V)
            out[t] = v
            window[1:] = window[:-1].copy()
            window[0] = v
        return out


def fit_ar(frames: np.ndarray, sequence_starts: np.ndarray, order: int,
           ridge: float = 1e-2) -> ARModel:
    """Fit AR(order) by ridge regression on frames with a full history.

    Parameters
    ----------
    frames : ndarray of shape (T, V)
        Normalised frames.
    sequence_starts : ndarray of int, shape (S,)
    order : int
    ridge : float
        Penalty on ``||coef||^2`` (per frame: scaled by the frame count).
    """
    index = valid_indices(np.asarray(sequence_starts), len(frames), order)
    if len(index) <= order * frames.shape[1]:
        raise ModelError(f"AR({order}): only {len(index)} frames with full history; need more "
                         f"than {order * frames.shape[1]}")
    X = np.hstack([past_matrix(frames, index, order), np.ones((len(index), 1))])
    Y = frames[index]
    penalty = ridge * len(index) * np.eye(X.shape[1])
    penalty[-1, -1] = 0.0
    solution = cho_solve(cho_factor(X.T @ X + penalty), X.T @ Y)
    resid = Y - X @ solution
    return ARModel(solution[:-1], solution[-1], np.cov(resid, rowvar=False))


class NearestNeighbour:
    """Nearest neighbour in the training frames on the known dims.

    Parameters
    ----------
    frames : ndarray of shape (M, V)
        Normalised training frames.
    """

    def __init__(self, frames: np.ndarray):
        self.frames = np.asarray(frames, dtype=np.float64)
        self._trees: dict[bytes, cKDTree] = {}

    def fill_in(self, v_partial: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Copy the missing dims from the closest training frame, (B, V) -> (B, V)."""
        key = np.asarray(known, bool).tobytes()
        if key not in self._trees:
            self._trees[key] = cKDTree(self.frames[:, known])
        _, nearest = self._trees[key].query(v_partial[:, known])
        out = np.array(v_partial, dtype=np.float64)
        out[:, ~known] = self.frames[nearest][:, ~known]
        return out
