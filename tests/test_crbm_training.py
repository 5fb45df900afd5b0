"""CD-k training: learning, determinism, checkpoints/resume, Ctrl-C, NaN guard."""

from dataclasses import replace

import numpy as np
import pytest

import model_export.training as training
from model_export.checkpoint import load_checkpoint
from model_export.training import TrainConfig, TrainingInterrupted, train_layer, valid_indices
from vpigeon.errors import ModelError


def _structured(T=400, V=6, seed=0):
    """Low-dimensional periodic data: 2 latent oscillators mixed into V dims."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 30.0
    latent = np.stack([np.sin(2 * np.pi * 1.3 * t), np.cos(2 * np.pi * 0.7 * t)], 1)
    x = latent @ rng.standard_normal((2, V)) + 0.05 * rng.standard_normal((T, V))
    return (x - x.mean(0)) / x.std(0)


CFG = TrainConfig(hidden=16, order=3, epochs=6, cd_k=1, lr=1e-2, lr_A=1e-3, batch_size=20,
                  checkpoint_every=2, ar_init=False)      # CD from a random start


def test_valid_indices_keep_history_inside_sequences():
    idx = valid_indices(np.array([0, 10, 12]), 20, 3)
    np.testing.assert_array_equal(idx, list(range(3, 10)) + list(range(15, 20)))


def test_training_lowers_reconstruction_error():
    x = _structured()
    _, hist = train_layer(x, np.array([0]), "gaussian", replace(CFG, epochs=25), 0, progress=False)
    assert hist[-1] < 0.5 * hist[0]


def test_training_is_deterministic_per_seed():
    x = _structured()
    a, _ = train_layer(x, np.array([0]), "gaussian", CFG, 3, progress=False)
    b, _ = train_layer(x, np.array([0]), "gaussian", CFG, 3, progress=False)
    c, _ = train_layer(x, np.array([0]), "gaussian", CFG, 4, progress=False)
    np.testing.assert_array_equal(a.W, b.W)
    assert not np.array_equal(a.W, c.W)


def test_resume_continues_bit_for_bit(tmp_path):
    x = _structured()
    full, hist_full = train_layer(x, np.array([0]), "gaussian", CFG, 1, progress=False)
    ck = tmp_path / "ck.npz"
    train_layer(x, np.array([0]), "gaussian", replace(CFG, epochs=2), 1, checkpoint=ck,
                progress=False)
    resumed, hist = train_layer(x, np.array([0]), "gaussian", CFG, 1, checkpoint=ck, resume=True,
                                progress=False)
    np.testing.assert_array_equal(full.W, resumed.W)
    assert hist == hist_full


def test_ctrl_c_saves_a_resumable_checkpoint(tmp_path, monkeypatch):
    x = _structured()
    ck = tmp_path / "ck.npz"
    real = training.run_epoch
    calls = {"n": 0}

    def interrupt_third(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(training, "run_epoch", interrupt_third)
    with pytest.raises(TrainingInterrupted, match="epoch 3"):
        train_layer(x, np.array([0]), "gaussian", replace(CFG, checkpoint_every=100), 2,
                    checkpoint=ck, progress=False)
    monkeypatch.setattr(training, "run_epoch", real)
    config = {**CFG.as_dict(), "checkpoint_every": 100, "visible": "gaussian", "seed": 2,
              "n_visible": 6}
    assert load_checkpoint(ck, config).epoch == 2
    resumed, _ = train_layer(x, np.array([0]), "gaussian", replace(CFG, checkpoint_every=100), 2,
                             checkpoint=ck, resume=True, progress=False)
    full, _ = train_layer(x, np.array([0]), "gaussian", replace(CFG, checkpoint_every=100), 2,
                          progress=False)
    np.testing.assert_array_equal(full.B, resumed.B)


def test_resume_refuses_other_hyperparameters(tmp_path):
    x = _structured()
    ck = tmp_path / "ck.npz"
    train_layer(x, np.array([0]), "gaussian", replace(CFG, epochs=2), 1, checkpoint=ck,
                progress=False)
    with pytest.raises(ModelError, match="hidden"):
        train_layer(x, np.array([0]), "gaussian", replace(CFG, hidden=8), 1, checkpoint=ck,
                    resume=True, progress=False)


def test_nan_guard_names_epoch_and_parameter():
    x = _structured() * 1e3
    with pytest.raises(ModelError, match=r"parameter \w+ became NaN/inf in epoch \d"):
        train_layer(x, np.array([0]), "gaussian", replace(CFG, lr=10.0, lr_A=10.0, dtype="float64"),
                    0, progress=False)


def test_binary_layer_learns_hidden_probabilities():
    rng = np.random.default_rng(5)
    pattern = (rng.random((4, 10)) < 0.5).astype(float)
    x = np.clip(pattern[np.arange(400) % 4] * 0.9 + 0.05, 0, 1)
    _, hist = train_layer(x, np.array([0]), "binary", replace(CFG, epochs=20, hidden=8), 0,
                          progress=False)
    assert hist[-1] < 0.5 * hist[0]


def _init_of(config, n_visible, seed, visible="gaussian"):
    """The initial parameters train_layer starts from (its generator's first draws)."""
    from model_export.params import init_params
    rng = np.random.Generator(np.random.PCG64(seed))
    return init_params(n_visible, config.hidden, config.order, rng, visible, config.init_scale,
                       config.hidden_bias_init)


def test_default_rate_of_A_learns_and_the_papers_does_not():
    """A at 1e-3 (the original code, the default) leaves its init; at 1e-5 (the paper) it stays near.

    On this toy problem (15 epochs) 1e-5 still moves A by 1.4x its tiny init
    norm (corr 0.59), 1e-3 by 11x (corr 0.18); on the paper-size model A at
    1e-5 kept a correlation of 0.9997 with its init (docs/results.md).
    """
    x = _structured()
    default = replace(TrainConfig(), hidden=16, order=3, epochs=15, cd_k=1, batch_size=20)
    assert default.lr_A == 1e-3 and default.hidden_bias_init == -1.0
    default = replace(default, ar_init=False)                 # A from its random init
    corr, moved = {}, {}
    for lr_A in (1e-3, 1e-5):
        config = replace(default, lr_A=lr_A)
        trained, _ = train_layer(x, np.array([0]), "gaussian", config, 7, progress=False)
        init = _init_of(config, x.shape[1], 7).A
        corr[lr_A] = np.corrcoef(trained.A.ravel(), init.ravel())[0, 1]
        moved[lr_A] = np.linalg.norm(trained.A - init) / np.linalg.norm(init)
    assert corr[1e-3] < 0.3 < corr[1e-5] and moved[1e-3] > 5 * moved[1e-5], (corr, moved)


def test_ar_warm_start_sets_A_to_the_ridge_solution_and_training_keeps_it_useful():
    from model_export.baselines import fit_ar
    from model_export.crbm import past_matrix
    x = _structured(T=600)
    starts = np.array([0])
    config = replace(TrainConfig(), hidden=16, order=3, epochs=0, cd_k=1, batch_size=20,
                     dtype="float64")
    assert config.ar_init
    start, _ = train_layer(x, starts, "gaussian", config, 2, progress=False)
    ar = fit_ar(x, starts, 3, 1e-3)
    np.testing.assert_allclose(start.A, ar.coef, atol=1e-10)
    np.testing.assert_allclose(start.b_v, ar.intercept, atol=1e-10)
    trained, _ = train_layer(x, starts, "gaussian", replace(config, epochs=10), 2, progress=False)
    idx = valid_indices(starts, len(x), 3)
    past = past_matrix(x, idx, 3)
    err = lambda p: np.mean((x[idx] - (p.b_v + past @ p.A)) ** 2)        # noqa: E731
    cold, _ = train_layer(x, starts, "gaussian", replace(config, epochs=10, ar_init=False), 2,
                          progress=False)
    assert err(trained) < 0.5 * err(cold)
