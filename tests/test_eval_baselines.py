"""Baselines: AR(N) by ridge regression, its Gaussian fill-in, nearest neighbour."""

import numpy as np

from model_export.baselines import ARModel, NearestNeighbour, fit_ar


def test_ar_recovers_a_known_ar2_process():
    rng = np.random.default_rng(0)
    M1 = np.array([[0.5, 0.2], [-0.1, 0.6]])
    M2 = np.array([[0.2, 0.0], [0.1, -0.3]])
    x = np.zeros((6000, 2))
    for t in range(2, 6000):
        x[t] = x[t - 1] @ M1 + x[t - 2] @ M2 + 0.3 + 0.1 * rng.standard_normal(2)
    ar = fit_ar(x, np.array([0]), 2, ridge=1e-8)
    np.testing.assert_allclose(ar.coef[:2], M1, atol=0.03)
    np.testing.assert_allclose(ar.coef[2:], M2, atol=0.03)
    np.testing.assert_allclose(np.diag(ar.resid_cov), 0.01, rtol=0.1)


def test_ar_fill_in_is_the_gaussian_conditional():
    rng = np.random.default_rng(1)
    L = rng.standard_normal((3, 3))
    cov = L @ L.T + 0.1 * np.eye(3)
    ar = ARModel(rng.standard_normal((3, 3)), rng.standard_normal(3), cov)
    past = rng.standard_normal((4, 3))
    partial = rng.standard_normal((4, 3))
    known = np.array([True, False, True])
    out = ar.fill_in(past, partial, known)
    mu = ar.predict(past)
    P = np.linalg.inv(cov)               # precision form of the same conditional
    expected = mu[:, 1] - ((partial - mu)[:, [0, 2]] @ P[1, [0, 2]]) / P[1, 1]
    np.testing.assert_allclose(out[:, 1], expected, atol=1e-10)
    np.testing.assert_array_equal(out[:, known], partial[:, known])


def test_ar_generation_without_noise_is_the_deterministic_recursion():
    ar = ARModel(np.array([[0.9]]), np.array([0.1]), np.array([[0.04]]))
    out = ar.generate(3, np.array([[1.0]]), np.random.default_rng(0), noise=False)
    np.testing.assert_allclose(out[:, 0], [1.0, 1.0, 1.0])
    noisy = ar.generate(2000, np.array([[1.0]]), np.random.default_rng(0))
    assert abs(np.std(np.diff(noisy[:, 0])) - 0.2 * np.sqrt(2 / 1.9)) < 0.03


def test_nearest_neighbour_copies_missing_dims_of_closest_frame():
    table = np.array([[0.0, 0.0, 5.0], [1.0, 1.0, 7.0], [3.0, 3.0, 9.0]])
    nn = NearestNeighbour(table)
    known = np.array([True, True, False])
    out = nn.fill_in(np.array([[0.9, 1.2, 0.0], [2.9, 2.0, 0.0]]), known)
    np.testing.assert_array_equal(out[:, 2], [7.0, 9.0])
    np.testing.assert_array_equal(out[:, :2], [[0.9, 1.2], [2.9, 2.0]])
