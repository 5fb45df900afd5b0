"""Contrastive-divergence training of (C)RBM layers, as in Taylor et al. / Zeiler et al.

CD-k (k = 10): the positive phase samples binary hiddens from their
probabilities; each negative step takes the visible mean (Gaussian: no
noise) and samples hiddens, except the last, which keeps probabilities. The
update is the difference of free-energy gradients
(:func:`model_export.crbm.free_energy_param_grads`) at the reconstruction and
at the data, averaged over a minibatch of 100 shuffled frames whose whole
history lies in one sequence. Learning rate 1e-3 for every parameter,
momentum 0 for 5 epochs then 0.9, weight decay 2e-4 on W, A and B,
initialisation 0.01 N(0, 1), hidden biases -1 + 0.01 N(0, 1): the original
CRBM code's values (``gaussiancrbm.m``). The paper's text gives A a rate of
1e-5 (``lr_A=1e-5``, ``--lr-a 1e-5``); at that rate A does not leave its
initialisation (measured in docs/results.md). A Gaussian layer's ``A`` and
``b_v`` start at the ridge AR(N) solution (:func:`ar_warm_start`,
``ar_init``), where their gradient leads but gets slowly (measured there too).

:func:`cd_gradients` and :func:`apply_update` are the plain reference of one
minibatch update; :func:`run_epoch` runs the fused in-place version
(:func:`model_export.cd_step.cd_update`), which the tests check against it.

Training runs in float32 by default (``TrainConfig.dtype``); the benchmark
``benchmarks/train_speed.py`` measures both precisions.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from model_export.cd_step import Workspace, cd_update
from model_export.checkpoint import TrainerState, load_checkpoint, save_checkpoint
from model_export.crbm import (dynamic_biases, free_energy_grad_difference, hidden_probs,
                               past_matrix, sample_bernoulli, visible_mean)
from model_export.params import CRBMParams, init_params
from vpigeon.errors import ModelError

_DECAYED = ("W", "A", "B")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters of one layer (defaults: the original CRBM code's, see the module docstring)."""

    hidden: int = 600
    order: int = 12
    epochs: int = 100
    cd_k: int = 10
    lr: float = 1e-3
    lr_A: float = 1e-3
    momentum: float = 0.9
    momentum_delay_epochs: int = 5
    weight_decay: float = 2e-4
    batch_size: int = 100
    past_noise_std: float = 0.0
    init_scale: float = 0.01
    hidden_bias_init: float = -1.0
    ar_init: bool = True
    dtype: str = "float32"
    checkpoint_every: int = 10

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class TrainingInterrupted(ModelError):
    """Training stopped by Ctrl-C after saving a checkpoint."""

    default_hint = "run the same command again with --resume to continue"


def valid_indices(sequence_starts: np.ndarray, n_frames: int, order: int) -> np.ndarray:
    """Frames whose ``order`` past frames lie in their own sequence.

    Parameters
    ----------
    sequence_starts : ndarray of int, shape (S,)
        First frame of each sequence (starts with 0).
    n_frames : int
        T, total frames.
    order : int

    Returns
    -------
    index : ndarray of int64, shape (M,)
    """
    ends = np.append(sequence_starts[1:], n_frames)
    parts = [np.arange(s + order, e) for s, e in zip(sequence_starts, ends) if e > s + order]
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)


def cd_chain(params: CRBMParams, v0: np.ndarray, bv: np.ndarray, bh: np.ndarray, k: int,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the CD-k Gibbs chain from the data.

    Parameters
    ----------
    v0 : ndarray of shape (B, V)
    bv, bh : ndarray of shapes (B, V), (B, H)
        Dynamic biases.

    Returns
    -------
    ph0 : ndarray of shape (B, H)
        Hidden probabilities at the data.
    vk : ndarray of shape (B, V)
        Visible mean after k steps.
    phk : ndarray of shape (B, H)
        Hidden probabilities at ``vk`` (not sampled).
    """
    ph0 = hidden_probs(params, v0, bh)
    h = sample_bernoulli(ph0, rng)
    for step in range(k):
        v = visible_mean(params, h, bv)
        ph = hidden_probs(params, v, bh)
        h = ph if step == k - 1 else sample_bernoulli(ph, rng)
    return ph0, v, ph


def cd_gradients(params: CRBMParams, v0: np.ndarray, past: np.ndarray, k: int,
                 rng: np.random.Generator) -> tuple[dict, float]:
    """CD-k update direction for one minibatch.

    Parameters
    ----------
    params : CRBMParams
    v0 : ndarray of shape (B, V)
        Data frames.
    past : ndarray of shape (B, N * V)
    k : int
        Gibbs steps.
    rng : numpy.random.Generator

    Returns
    -------
    grads : dict
        Ascent direction ``grad F(v_k) - grad F(v0)`` per parameter, shapes as
        the parameters.
    recon_error : float
        Mean over frames of ``||v0 - v_k||^2``.
    """
    bv, bh = dynamic_biases(params, past)
    ph0, vk, phk = cd_chain(params, v0, bv, bh, k, rng)
    grads = free_energy_grad_difference(params, v0, ph0, vk, phk, past)
    return grads, float(((v0 - vk) ** 2).sum(axis=1).mean())


def apply_update(params: CRBMParams, velocity: dict, grads: dict, momentum: float,
                 config: TrainConfig) -> None:
    """Momentum step in place: ``vel = m vel + lr (grad - wd theta)``; ``theta += vel``."""
    for key, grad in grads.items():
        theta = getattr(params, key)
        lr = config.lr_A if key == "A" else config.lr
        step = grad - config.weight_decay * theta if key in _DECAYED else grad
        vel = velocity[key]
        vel *= momentum
        vel += lr * step
        theta += vel


def _first_nonfinite(params: CRBMParams) -> str | None:
    for key, value in params.arrays().items():
        if not np.all(np.isfinite(value)):
            return key
    return None


def _nan_guard(params: CRBMParams, name: str, epoch: int, batch: int | None) -> None:
    bad = _first_nonfinite(params)
    if bad is not None:
        where = f"epoch {epoch + 1}" + ("" if batch is None else f", minibatch {batch}")
        raise ModelError(f"{name}: parameter {bad} became NaN/inf in {where}",
                         hint="retrain with a smaller learning rate (--lr) or check the data "
                              "for extreme values")


def run_epoch(state: TrainerState, frames: np.ndarray, index: np.ndarray,
              config: TrainConfig, rng: np.random.Generator, name: str) -> float:
    """One pass over shuffled ``index`` in minibatches; returns mean recon error.

    Parameters
    ----------
    frames : ndarray of shape (T, V), the working dtype
    index : ndarray of int, shape (M,)
        Valid frames (see :func:`valid_indices`).
    """
    params, N = state.params, state.params.order
    momentum = config.momentum if state.epoch >= config.momentum_delay_epochs else 0.0
    order = rng.permutation(index)
    ws = Workspace.allocate(config.batch_size, params.n_visible, params.n_hidden, frames.dtype)
    rates = {k: (config.lr_A if k == "A" else config.lr) for k in params.arrays()}
    errors = []
    for b, start in enumerate(range(0, len(order), config.batch_size)):
        idx = order[start:start + config.batch_size]
        past = past_matrix(frames, idx, N)
        if config.past_noise_std > 0:
            past += config.past_noise_std * rng.standard_normal(past.shape, dtype=past.dtype)
        with np.errstate(over="ignore", invalid="ignore"):   # the NaN guard reports these
            err = cd_update(params, state.velocity, frames[idx], past, config.cd_k, rng, rates,
                            momentum, config.weight_decay, ws)
        if not np.isfinite(err):
            _nan_guard(params, name, state.epoch, b)
        errors.append(err)
    _nan_guard(params, name, state.epoch, None)
    return float(np.mean(errors))


def ar_warm_start(params: CRBMParams, frames: np.ndarray, sequence_starts: np.ndarray,
                  ridge: float = 1e-3) -> None:
    """Set ``A`` and ``b_v`` of a Gaussian layer to the ridge AR(N) solution, in place.

    The visible mean given the past is ``b_v + past A`` (plus the hidden
    units' share), so the least-squares AR fit is where A's CD gradient
    leads; gradient descent gets there slowly because 12 lags of smooth
    motion are strongly correlated (docs/results.md, "A warm start").
    """
    from model_export.baselines import fit_ar

    ar = fit_ar(np.asarray(frames, np.float64), sequence_starts, params.order, ridge)
    params.A[...] = ar.coef
    params.b_v[...] = ar.intercept


def _fresh_state(n_visible: int, visible: str, config: TrainConfig,
                 rng: np.random.Generator, frames: np.ndarray | None = None,
                 sequence_starts: np.ndarray | None = None) -> TrainerState:
    params = init_params(n_visible, config.hidden, config.order, rng, visible,
                         config.init_scale, config.hidden_bias_init).astype(config.dtype)
    if config.ar_init and visible == "gaussian" and config.order > 0 and frames is not None:
        try:
            ar_warm_start(params, frames, sequence_starts)
        except ModelError as exc:          # too few frames for AR(N): keep the random start
            log.info("no AR warm start: %s", exc)
    velocity = {k: np.zeros_like(v) for k, v in params.arrays().items()}
    return TrainerState(params, velocity, 0, rng.bit_generator.state, [])


def train_layer(frames: np.ndarray, sequence_starts: np.ndarray, visible: str,
                config: TrainConfig, seed: int, name: str = "layer1",
                checkpoint: Path | None = None, resume: bool = False,
                progress: bool = True) -> tuple[CRBMParams, list]:
    """Train one (C)RBM layer by CD-k.

    Parameters
    ----------
    frames : ndarray of shape (T, V)
        Normalised frames (Gaussian) or probabilities in [0, 1] (binary).
    sequence_starts : ndarray of int, shape (S,)
    visible : {"gaussian", "binary"}
    config : TrainConfig
    seed : int
        Seeds the layer's ``numpy.random.Generator`` (PCG64).
    name : str
        Used in messages and the progress bar.
    checkpoint : Path, optional
        Where to save every ``config.checkpoint_every`` epochs, at the end
        and on Ctrl-C.
    resume : bool
        Continue from ``checkpoint`` if it exists.

    Returns
    -------
    params : CRBMParams (float64)
    recon_history : list of float, one per epoch
    """
    frames = np.ascontiguousarray(frames, dtype=config.dtype)
    index = valid_indices(np.asarray(sequence_starts), len(frames), config.order)
    if len(index) == 0:
        raise ModelError(f"{name}: no frame has {config.order} past frames inside its sequence",
                         hint="use longer sequences or a smaller --order")
    rng = np.random.Generator(np.random.PCG64(seed))
    ckpt_config = {**config.as_dict(), "visible": visible, "seed": seed, "n_visible": frames.shape[1]}
    if resume and checkpoint is not None and Path(checkpoint).is_file():
        state = load_checkpoint(checkpoint, ckpt_config)
        rng.bit_generator.state = state.rng_state
    else:
        state = _fresh_state(frames.shape[1], visible, config, rng, frames, sequence_starts)
    _train_epochs(state, frames, index, config, rng, name, checkpoint, ckpt_config, progress)
    return state.params.astype(np.float64), state.recon_history


def _train_epochs(state, frames, index, config, rng, name, checkpoint, ckpt_config, progress):
    bar = tqdm(total=config.epochs, initial=state.epoch, desc=name, unit="epoch",
               disable=not progress, dynamic_ncols=True)
    try:
        while state.epoch < config.epochs:
            state.rng_state = rng.bit_generator.state
            start_of_epoch = state.snapshot()
            try:
                err = run_epoch(state, frames, index, config, rng, name)
            except KeyboardInterrupt:
                if checkpoint is not None:
                    save_checkpoint(checkpoint, start_of_epoch, ckpt_config)
                raise TrainingInterrupted(
                    f"{name}: interrupted in epoch {start_of_epoch.epoch + 1}; checkpoint of "
                    f"{start_of_epoch.epoch} epochs saved to {checkpoint}") from None
            state.epoch += 1
            state.recon_history.append(err)
            bar.update(1)
            bar.set_postfix(recon=f"{err:.4f}")
            if checkpoint is not None and (state.epoch % config.checkpoint_every == 0
                                           or state.epoch == config.epochs):
                state.rng_state = rng.bit_generator.state
                save_checkpoint(checkpoint, state, ckpt_config)
    finally:
        bar.close()


def config_from_json(text: str) -> TrainConfig:
    """Inverse of ``json.dumps(config.as_dict())``."""
    return TrainConfig(**json.loads(text))
