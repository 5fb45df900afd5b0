"""Correctness of the shared (C)RBM math on tiny models (brute force, finite differences)."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from model_export.crbm import (dynamic_biases, free_energy, free_energy_grad_difference,
                               free_energy_grad_v, free_energy_param_grads, hidden_probs,
                               past_matrix, sig, softplus)
from model_export.params import init_params


def _tiny(visible, V=3, H=6, N=2, seed=0, scale=0.7):
    return init_params(V, H, N, np.random.default_rng(seed), visible, scale)


def _energy(p, v, h, bv, bh):
    vis = 0.5 * np.sum((v - bv) ** 2) if p.visible == "gaussian" else -v @ bv
    return vis - h @ bh - v @ p.W @ h


@pytest.mark.parametrize("visible", ["gaussian", "binary"])
def test_free_energy_equals_brute_force_sum_over_hiddens(visible):
    p = _tiny(visible, H=8)
    rng = np.random.default_rng(1)
    past = rng.standard_normal((4, p.A.shape[0]))
    v = rng.standard_normal((4, 3)) if visible == "gaussian" else (rng.random((4, 3)) < .5) * 1.
    bv, bh = dynamic_biases(p, past)
    states = np.array(list(itertools.product([0.0, 1.0], repeat=p.n_hidden)))
    for b in range(4):
        energies = np.array([_energy(p, v[b], h, bv[b], bh[b]) for h in states])
        brute = -np.log(np.sum(np.exp(-energies)))
        assert free_energy(p, v[b:b + 1], bv[b:b + 1], bh[b:b + 1])[0] == pytest.approx(brute, abs=1e-9)


@pytest.mark.parametrize("visible", ["gaussian", "binary"])
def test_grad_v_matches_finite_differences(visible):
    p = _tiny(visible)
    rng = np.random.default_rng(2)
    past = rng.standard_normal((1, p.A.shape[0]))
    v = rng.standard_normal((1, 3))
    bv, bh = dynamic_biases(p, past)
    g = free_energy_grad_v(p, v, bv, bh)[0]
    eps = 1e-6
    for i in range(3):
        dv = np.zeros((1, 3))
        dv[0, i] = eps
        fd = (free_energy(p, v + dv, bv, bh)[0] - free_energy(p, v - dv, bv, bh)[0]) / (2 * eps)
        assert g[i] == pytest.approx(fd, rel=1e-6, abs=1e-8)


@pytest.mark.parametrize("visible", ["gaussian", "binary"])
def test_param_grads_match_finite_differences(visible):
    p = _tiny(visible)
    rng = np.random.default_rng(3)
    past = rng.standard_normal((5, p.A.shape[0]))
    v = rng.standard_normal((5, 3))

    def mean_f(q):
        bv, bh = dynamic_biases(q, past)
        return free_energy(q, v, bv, bh).mean()

    bv, bh = dynamic_biases(p, past)
    grads = free_energy_param_grads(p, v, past, bv, bh)
    eps = 1e-6
    for key, theta in p.arrays().items():
        for idx in list(np.ndindex(theta.shape))[:: max(1, theta.size // 7)]:
            old = theta[idx]
            theta[idx] = old + eps
            up = mean_f(p)
            theta[idx] = old - eps
            down = mean_f(p)
            theta[idx] = old
            assert grads[key][idx] == pytest.approx((up - down) / (2 * eps), rel=1e-5, abs=1e-8), key


def test_grad_difference_equals_difference_of_grads():
    p = _tiny("gaussian")
    rng = np.random.default_rng(4)
    past = rng.standard_normal((7, p.A.shape[0]))
    v0, vk = rng.standard_normal((7, 3)), rng.standard_normal((7, 3))
    bv, bh = dynamic_biases(p, past)
    fast = free_energy_grad_difference(p, v0, hidden_probs(p, v0, bh), vk,
                                       hidden_probs(p, vk, bh), past)
    g0, gk = (free_energy_param_grads(p, x, past, bv, bh) for x in (v0, vk))
    for key in fast:
        np.testing.assert_allclose(fast[key], gk[key] - g0[key], atol=1e-12)


@given(st.floats(-1e4, 1e4))
@settings(max_examples=60, deadline=None)
def test_softplus_and_sigmoid_never_overflow(x):
    arr = np.array([x, -x], dtype=np.float32)
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        sp = softplus(arr)
        s = sig(arr)
    assert np.all(np.isfinite(sp)) and np.all(sp >= 0)
    assert np.all((s >= 0) & (s <= 1))
    if abs(x) > 100:
        assert sp.max() == pytest.approx(abs(x), rel=1e-6)


def test_past_matrix_is_lag_one_first():
    frames = np.arange(20, dtype=float).reshape(10, 2)
    past = past_matrix(frames, np.array([5, 9]), 3)
    np.testing.assert_array_equal(past[0], np.concatenate([frames[4], frames[3], frames[2]]))
    np.testing.assert_array_equal(past[1], np.concatenate([frames[8], frames[7], frames[6]]))
