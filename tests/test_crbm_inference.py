"""Generation steps, model files, fill-in and Gibbs statistics on tiny models."""

import itertools

import numpy as np
import pytest

from model_export.crbm import dynamic_biases, free_energy, hidden_probs, sample_bernoulli, visible_mean
from model_export.fillin import (FreeEnergyFill, GibbsFill1, GibbsFill2,
                                 fill_in_free_energy_frame)
from model_export.inference import (CRBMModel, generate, generate_1layer, generate_step_1layer,
                                    generate_step_2layer, init_params, load_model, save_model)
from vpigeon.errors import ModelError


def _model(V=4, H1=6, H2=5, N=3, N2=2, seed=0, scale=0.3):
    rng = np.random.default_rng(seed)
    l1 = init_params(V, H1, N, rng, "gaussian", scale)
    l2 = init_params(H1, H2, N2, rng, "binary", scale)
    return CRBMModel(l1, l2, rng.standard_normal(V), 1 + rng.random(V),
                     rng.standard_normal((N + N2, V)), {"init_scale": 0.01})


def test_save_load_roundtrip(tmp_path):
    m = _model()
    save_model(tmp_path, m)
    back = load_model(tmp_path)
    for a, b in zip((m.layer1, m.layer2), (back.layer1, back.layer2)):
        for key, value in a.arrays().items():
            np.testing.assert_array_equal(value, b.arrays()[key])
    assert back.layer2.visible == "binary" and back.meta["order"] == 3
    with np.load(tmp_path / "model.npz") as f:
        assert set(f.files) >= {"layer1.W", "layer2.B", "norm.mean", "norm.std", "seed_history"}
        assert f["layer1.A"].shape == (12, 4)


def test_load_names_missing_key(tmp_path):
    m = _model()
    save_model(tmp_path, m)
    with np.load(tmp_path / "model.npz") as f:
        arrays = {k: f[k] for k in f.files if k != "layer1.B"}
    np.savez(tmp_path / "model.npz", **arrays)
    with pytest.raises(ModelError, match="layer1.B"):
        load_model(tmp_path)


def test_step_1layer_with_no_gibbs_is_mean_field():
    m = _model()
    rng = np.random.default_rng(1)
    v_past = rng.standard_normal((3, 4))
    z = rng.standard_normal(4)
    v, p = generate_step_1layer(m, v_past, np.zeros((0, 6)), z, 0.5)
    L = m.layer1
    bv = L.b_v + np.concatenate(v_past) @ L.A
    bh = L.b_h + np.concatenate(v_past) @ L.B
    p_ref = 1 / (1 + np.exp(-((v_past[0] + 0.5 * z) @ L.W + bh)))
    np.testing.assert_allclose(p, p_ref)
    np.testing.assert_allclose(v, p_ref @ L.W.T + bv)


def test_generation_uses_lag_one_first_history():
    """With W = 0 a CRBM is a linear AR model: check against an explicit recursion."""
    m = _model()
    L = m.layer1
    L.W[:] = 0.0
    seed = np.random.default_rng(2).standard_normal((5, 4))
    out = generate_1layer(L, 6, seed, np.random.default_rng(3))
    hist = list(seed[-3:])                       # oldest first
    for t in range(6):
        expected = L.b_v + sum(hist[-1 - lag] @ L.A[lag * 4:(lag + 1) * 4] for lag in range(3))
        np.testing.assert_allclose(out[t], expected, atol=1e-12)
        hist.append(expected)


def test_generation_is_reproducible_per_seed_and_any_length():
    m = _model()
    a = generate(m, 7, np.random.default_rng(5))
    b = generate(m, 7, np.random.default_rng(5))
    c = generate(m, 7, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (7, 4) and not np.array_equal(a, c)


def test_step_2layer_outputs_and_u_threshold():
    m = _model()
    rng = np.random.default_rng(4)
    v_past, h1_past = rng.standard_normal((3, 4)), rng.random((2, 6))
    ones = generate_step_2layer(m, v_past, h1_past, np.zeros((4, 5)))     # u=0: h2 all 1
    zeros = generate_step_2layer(m, v_past, h1_past, np.ones((4, 5)))     # u=1: h2 all 0
    l1, l2 = m.layer1, m.layer2
    bv2 = l2.b_v + h1_past.ravel() @ l2.A
    h1_after = 1 / (1 + np.exp(-(np.ones(5) @ l2.W.T + bv2)))
    assert ones[1].shape == (6,) and ones[0].shape == (4,)
    assert not np.allclose(ones[0], zeros[0])
    # after the K loop h1 = sig(1 W2^T + bv2); final mean-field from there
    p2 = 1 / (1 + np.exp(-(h1_after @ l2.W + l2.b_h + h1_past.ravel() @ l2.B)))
    h1 = 1 / (1 + np.exp(-(p2 @ l2.W.T + bv2)))
    np.testing.assert_allclose(ones[1], h1)
    np.testing.assert_allclose(ones[0], h1 @ l1.W.T + l1.b_v + v_past.ravel() @ l1.A)


def test_cg_fill_in_reaches_brute_force_minimum():
    m = _model(H1=8, scale=0.8, seed=7)
    L = m.layer1
    rng = np.random.default_rng(8)
    v_past = rng.standard_normal((3, 4))
    truth = rng.standard_normal(4)
    known = np.array([1.0, 0.0, 1.0, 0.0])
    v = fill_in_free_energy_frame(L, v_past, truth, known)
    bv, bh = dynamic_biases(L, v_past.reshape(1, -1))
    grid = np.linspace(-10, 10, 801)
    a, b = np.meshgrid(grid + bv[0, 1], grid + bv[0, 3], indexing="ij")
    cand = np.tile(truth, (a.size, 1))
    cand[:, 1], cand[:, 3] = a.ravel(), b.ravel()
    f = free_energy(L, cand, np.repeat(bv, len(cand), 0), np.repeat(bh, len(cand), 0))
    best = cand[np.argmin(f)]
    f_cg = free_energy(L, v[None], bv, bh)[0]
    assert f_cg <= f.min() + 1e-6
    np.testing.assert_allclose(v[[1, 3]], best[[1, 3]], atol=0.05)
    np.testing.assert_array_equal(v[[0, 2]], truth[[0, 2]])


def test_batched_cg_equals_per_frame_cg():
    m = _model(seed=9)
    L = m.layer1
    rng = np.random.default_rng(10)
    window = rng.standard_normal((5, 3, 4))
    partial = rng.standard_normal((5, 4))
    known = np.array([True, False, True, True])
    fe = FreeEnergyFill(L)
    batched = fe.fill(fe.prepare(window), partial, known)
    for b in range(5):
        single = fill_in_free_energy_frame(L, window[b, ::-1], partial[b], known)
        np.testing.assert_allclose(batched[b], single, atol=1e-4)


def test_gibbs_chain_samples_the_model_marginal():
    """A long chain with the package's conditionals matches exp(-F(v)) / Z (binary RBM)."""
    rng = np.random.default_rng(11)
    p = init_params(3, 4, 0, rng, "binary", 1.0)
    states = np.array(list(itertools.product([0.0, 1.0], repeat=3)))
    bv, bh = dynamic_biases(p, np.zeros((len(states), 0)))
    exact = np.exp(-free_energy(p, states, bv, bh))
    exact /= exact.sum()
    chains = 400
    bvc, bhc = dynamic_biases(p, np.zeros((chains, 0)))
    v = (rng.random((chains, 3)) < 0.5).astype(float)
    counts = np.zeros(8)
    for step in range(300):
        h = sample_bernoulli(hidden_probs(p, v, bhc), rng)
        v = sample_bernoulli(visible_mean(p, h, bvc), rng)
        if step >= 50:
            counts += np.bincount((v @ [4, 2, 1]).astype(int), minlength=8)
    empirical = counts / counts.sum()
    np.testing.assert_allclose(empirical, exact, atol=0.01)


def test_bernoulli_samples_match_conditional_probabilities():
    m = _model()
    L = m.layer1
    rng = np.random.default_rng(12)
    v = rng.standard_normal((1, 4))
    bh = L.b_h + rng.standard_normal((1, 6))
    ph = hidden_probs(L, v, bh)
    draws = sample_bernoulli(np.repeat(ph, 20000, axis=0), rng)
    np.testing.assert_allclose(draws.mean(axis=0), ph[0], atol=0.015)


def test_gibbs_fill_in_keeps_known_dims_and_blend_endpoints():
    m = _model()
    rng = np.random.default_rng(13)
    window = rng.standard_normal((6, 5, 4))
    partial = rng.standard_normal((6, 4))
    known = np.array([True, True, False, True])
    for method in (GibbsFill1(m.layer1), GibbsFill2(m, alpha=0.0), GibbsFill2(m, alpha=1.0)):
        out = method.fill(method.prepare(window), partial, known, np.random.default_rng(1))
        np.testing.assert_array_equal(out[:, known], partial[:, known])
        assert np.all(np.isfinite(out))
    # alpha = 0: purely bottom-up, so layer 2 has no influence at all
    m2 = _model()
    m2.layer2.W *= 5.0
    a = GibbsFill2(m, alpha=0.0).fill(GibbsFill2(m, alpha=0.0).prepare(window), partial, known,
                                      np.random.default_rng(1))
    b = GibbsFill2(m2, alpha=0.0).fill(GibbsFill2(m2, alpha=0.0).prepare(window), partial, known,
                                       np.random.default_rng(1))
    np.testing.assert_allclose(a, b)
