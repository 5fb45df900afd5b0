"""Fill-in graph vs the scipy CG reference (model_export.fillin.free_energy_fill).

The graph runs a fixed number of CG iterations; it must land within 0.1 (mm
for position dims, rad for angles) of the converged scipy CG minimum on the
un-normalised frame, and its free energy may exceed the reference's by at
most FE_TOL.
"""

from __future__ import annotations

import numpy as np
import pytest
from onnx.reference import ReferenceEvaluator

from model_export.crbm import dynamic_biases, free_energy
from model_export.fillin import free_energy_fill
from model_export.onnx_graphs import build_fillin
from helpers.models import FE_TOL, V, f32, ort_session, random_model

def reference_fill(model, v_past, partial, known):
    """scipy CG fill-in on normalised frames; returns (v (V,), F(v))."""
    l1 = model.layer1
    bv, bh = dynamic_biases(l1, v_past.reshape(1, -1))
    pn = (partial - model.norm_mean) / model.norm_std
    start = np.where(known, pn, v_past[0])[None]
    v = free_energy_fill(l1, bv, bh, start, known, gtol=1e-9)
    return v[0], free_energy(l1, v, bv, bh)[0], (bv, bh)


MASKS = {"right_foot": np.r_[np.ones(18), np.zeros(6)].astype(bool),
         "both_feet": np.r_[np.ones(12), np.zeros(12)].astype(bool),
         "head": np.r_[np.ones(6), np.zeros(6), np.ones(12)].astype(bool),
         "scattered": np.arange(V) % 3 != 0}


@pytest.mark.parametrize("mask", sorted(MASKS))
@pytest.mark.parametrize("seed", [0, 1])
def test_fillin_matches_scipy_cg(mask, seed):
    known = MASKS[mask]
    model = random_model(layers=1, H1=32, seed=seed, scale1=0.25)
    rng = np.random.default_rng(300 + seed)
    v_past = f32(rng.standard_normal((12, V)))
    truth = f32(rng.standard_normal(V) * model.norm_std + model.norm_mean)
    partial = np.where(known, truth, np.nan)
    v_ref, f_ref, (bv, bh) = reference_fill(model, v_past, np.where(known, truth, 0.0), known)
    feed = {"v_past": v_past.astype(np.float32), "partial": partial.astype(np.float32),
            "known": known.astype(np.float32)}
    graph = build_fillin(model, 10)
    for impl in (ReferenceEvaluator(graph), ort_session(graph)):
        v, h1, frame = impl.run(None, feed)
        np.testing.assert_array_equal(frame[known], partial[known].astype(np.float32))
        ref_frame = v_ref * model.norm_std + model.norm_mean
        assert np.abs(frame - ref_frame).max() <= 0.1
        f_graph = free_energy(model.layer1, v.astype(np.float64)[None], bv, bh)[0]
        assert f_graph <= f_ref + FE_TOL
        np.testing.assert_allclose(h1, 1 / (1 + np.exp(-(v @ model.layer1.W + bh[0]))), atol=1e-5)


def test_fillin_all_known_is_identity_and_gives_h1():
    model = random_model(layers=1, seed=5)
    rng = np.random.default_rng(9)
    v_past = rng.standard_normal((12, V)).astype(np.float32)
    partial = (rng.standard_normal(V) * model.norm_std + model.norm_mean).astype(np.float32)
    v, h1, frame = ort_session(build_fillin(model, 10)).run(
        None, {"v_past": v_past, "partial": partial, "known": np.ones(V, np.float32)})
    np.testing.assert_allclose(frame, partial, rtol=1e-6, atol=1e-4)
    assert np.all(np.isfinite(h1)) and np.all((h1 > 0) & (h1 < 1))
