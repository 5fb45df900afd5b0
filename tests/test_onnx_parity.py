"""Parity of the ONNX graphs with the numpy reference (model_export.inference).

Three implementations on the same inputs and noise: the numpy reference
(float64), onnx.reference.ReferenceEvaluator and onnxruntime. Random models of
the paper's structure at small sizes keep this fast; one paper-size case
checks the full graph in onnxruntime.
"""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx.reference import ReferenceEvaluator

from model_export import inference
from model_export.onnx_graphs import (IR_VERSION, OPSET, build_fillin, build_generate_1layer,
                                      build_generate_2layer)
from model_export.params import CRBMModel
from helpers.models import V, f32, ort_session, random_model

def run_both(m: onnx.ModelProto, feed: dict) -> list[list[np.ndarray]]:
    feed32 = {k: np.asarray(v, np.float32) for k, v in feed.items()}
    return [ReferenceEvaluator(m).run(None, feed32), ort_session(m).run(None, feed32)]


def test_graphs_pin_opset_ir_and_pass_full_check():
    model = random_model()
    for m in (build_generate_2layer(model, 5), build_generate_1layer(model, 5), build_fillin(model, 3)):
        onnx.checker.check_model(m, full_check=True)
        assert m.ir_version == IR_VERSION
        assert [(o.domain, o.version) for o in m.opset_import] == [("", OPSET)]
        ops = {n.op_type for n in m.graph.node}
        assert not ops & {"RandomUniform", "RandomNormal", "RandomUniformLike", "RandomNormalLike",
                          "Multinomial", "Bernoulli"}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generate_2layer_matches_numpy(seed):
    model = random_model(seed=seed)
    rng = np.random.default_rng(100 + seed)
    v_past, h1_past = f32(rng.standard_normal((12, V))), f32(rng.random((12, 16)))
    u = f32(rng.random((30, 20)))
    v_ref, h1_ref = inference.generate_step_2layer(model, v_past, h1_past, u)
    for v, h1, frame in run_both(build_generate_2layer(model, 30),
                                 {"v_past": v_past, "h1_past": h1_past, "u": u}):
        assert np.abs(v - v_ref).max() <= 1e-4
        assert np.abs(h1 - h1_ref).max() <= 1e-4
        np.testing.assert_allclose(frame, v_ref * model.norm_std + model.norm_mean, atol=1e-3, rtol=1e-5)


@pytest.mark.parametrize("seed", [0, 1])
def test_generate_1layer_matches_numpy(seed):
    model = random_model(layers=1, seed=seed, scale1=0.1)
    rng = np.random.default_rng(200 + seed)
    v_past, u, z = f32(rng.standard_normal((12, V))), f32(rng.random((30, 16))), f32(rng.standard_normal(V))
    v_ref, p_ref = inference.generate_step_1layer(model, v_past, u, z, model.init_scale)
    for v, p, _ in run_both(build_generate_1layer(model, 30), {"v_past": v_past, "u": u, "z": z}):
        assert np.abs(v - v_ref).max() <= 1e-4
        assert np.abs(p - p_ref).max() <= 1e-4


def test_float16_storage_matches_numpy_on_rounded_weights():
    """fp16 storage changes only the weights: parity holds against fp16-rounded params."""
    model = random_model(seed=3)
    rounded = CRBMModel(*(p.astype(np.float16).astype(np.float64) for p in (model.layer1, model.layer2)),
                        model.norm_mean, model.norm_std, model.seed_history, model.meta)
    rng = np.random.default_rng(7)
    feed = {"v_past": f32(rng.standard_normal((12, V))), "h1_past": f32(rng.random((12, 16))),
            "u": f32(rng.random((30, 20)))}
    v_ref, h1_ref = inference.generate_step_2layer(rounded, feed["v_past"], feed["h1_past"], feed["u"])
    for v, h1, _ in run_both(build_generate_2layer(model, 30, np.float16), feed):
        assert np.abs(v - v_ref).max() <= 1e-4
        assert np.abs(h1 - h1_ref).max() <= 1e-4


def test_generate_2layer_paper_size_in_onnxruntime():
    model = random_model(H1=600, H2=600, seed=4, scale1=0.05, scale2=0.02)
    rng = np.random.default_rng(8)
    v_past, h1_past, u = f32(rng.standard_normal((12, V))), f32(rng.random((12, 600))), f32(rng.random((30, 600)))
    v_ref, h1_ref = inference.generate_step_2layer(model, v_past, h1_past, u)
    v, h1, _ = ort_session(build_generate_2layer(model, 30)).run(
        None, {"v_past": v_past.astype(np.float32), "h1_past": h1_past.astype(np.float32),
               "u": u.astype(np.float32)})
    assert np.abs(v - v_ref).max() <= 1e-4
    assert np.abs(h1 - h1_ref).max() <= 1e-4


def test_generate_2layer_with_the_last_gibbs_state_matches_the_reference():
    """final="sample" (no final mean-field step): graph and numpy reference agree too."""
    model = random_model(seed=4)
    rng = np.random.default_rng(8)
    v_past, h1_past = f32(rng.standard_normal((12, 24))), f32(rng.random((12, 16)))
    u = f32(rng.random((30, 20)))
    v_ref, h1_ref = inference.generate_step_2layer(model, v_past, h1_past, u, final="sample")
    v_mean, _ = inference.generate_step_2layer(model, v_past, h1_past, u)
    assert np.abs(v_ref - v_mean).max() > 1e-3                       # it is another step
    sess = ort_session(build_generate_2layer(model, 30, final="sample"))
    v, h1, _ = sess.run(None, {"v_past": v_past.astype(np.float32),
                               "h1_past": h1_past.astype(np.float32), "u": u.astype(np.float32)})
    np.testing.assert_allclose(v, v_ref, atol=1e-4)
    np.testing.assert_allclose(h1, h1_ref, atol=1e-4)
