"""The fused in-place CD step equals the reference update (cd_gradients + apply_update)."""

import numpy as np
import pytest

from model_export.cd_step import Workspace, cd_update
from model_export.crbm import past_matrix
from model_export.params import init_params
from model_export.training import TrainConfig, apply_update, cd_gradients


@pytest.mark.parametrize("visible,order,batch", [("gaussian", 3, 20), ("binary", 2, 20),
                                                 ("gaussian", 0, 17), ("binary", 3, 7)])
def test_fused_step_matches_the_reference(visible, order, batch):
    rng = np.random.default_rng(1)
    V, H = 9, 13
    frames = rng.standard_normal((80, V)) if visible == "gaussian" else rng.random((80, V))
    ref = init_params(V, H, order, rng, visible, hidden_bias=-1.0)
    fast = ref.copy()
    vel_ref = {k: 1e-3 * rng.standard_normal(v.shape) for k, v in ref.arrays().items()}
    vel_fast = {k: v.copy() for k, v in vel_ref.items()}
    config = TrainConfig(lr=0.05, lr_A=0.02, weight_decay=0.01, dtype="float64")
    rates = {k: (config.lr_A if k == "A" else config.lr) for k in ref.arrays()}
    ws = Workspace.allocate(20, V, H, np.float64)
    idx = np.arange(order, order + batch)
    past = past_matrix(frames, idx, order) if order else np.zeros((batch, 0))
    for step in range(3):                         # several steps: momentum buffers carry over
        r1, r2 = (np.random.Generator(np.random.PCG64(step)) for _ in range(2))
        grads, err_ref = cd_gradients(ref, frames[idx], past, 2, r1)
        apply_update(ref, vel_ref, grads, 0.9, config)
        err_fast = cd_update(fast, vel_fast, frames[idx], past, 2, r2, rates, 0.9,
                             config.weight_decay, ws)
        assert err_fast == pytest.approx(err_ref, rel=1e-12)
        for key in ref.arrays():
            np.testing.assert_allclose(getattr(fast, key), getattr(ref, key), rtol=1e-10, atol=1e-13)
            np.testing.assert_allclose(vel_fast[key], vel_ref[key], rtol=1e-10, atol=1e-13)


def test_hidden_biases_start_near_minus_one():
    p = init_params(4, 500, 2, np.random.default_rng(0), hidden_bias=-1.0)
    assert abs(p.b_h.mean() + 1.0) < 0.01 and 0.005 < p.b_h.std() < 0.015
    assert abs(p.W.mean()) < 0.01 and abs(p.b_v.mean()) < 0.01
