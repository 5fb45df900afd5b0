"""Small random CRBMs and onnxruntime sessions for the model, bundle and daemon tests."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort

from model_export.params import CRBMModel, init_params

#: allowed free-energy excess of the graph's fixed-iteration result over converged scipy CG
FE_TOL = 1e-3
V = 24


def random_model(H1=16, H2=20, N=12, N2=12, layers=2, seed=0, scale1=0.3, scale2=0.1) -> CRBMModel:
    rng = np.random.default_rng(seed)
    l1 = init_params(V, H1, N, rng, scale=scale1)
    l2 = init_params(H1, H2, N2, rng, visible="binary", scale=scale2) if layers == 2 else None
    hist = N + (N2 if layers == 2 else 0)
    return CRBMModel(l1, l2, rng.standard_normal(V) * 20, rng.random(V) * 10 + 0.5,
                     rng.standard_normal((hist, V)), {"init_scale": 0.01})


def ort_session(m: onnx.ModelProto) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    return ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])


def f32(x):
    """Round to float32 and back, so the reference sees the graph's exact inputs."""
    return np.asarray(x, np.float32).astype(np.float64)
