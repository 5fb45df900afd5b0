"""Training checkpoints: the whole trainer state of one layer in one ``.npz``.

A checkpoint holds the parameters and momentum buffers at the **start** of
an epoch, the epoch number, the random generator's state and the
reconstruction-error history, so a resumed run continues bit for bit as the
uninterrupted run would have.

Keys: ``param.<name>``, ``velocity.<name>`` (name in W, A, B, b_v, b_h),
``epoch`` (int), ``rng_state`` (JSON str), ``recon_history`` (E,),
``config`` (JSON str), ``visible`` (str).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model_export.params import CRBMParams
from vpigeon.errors import ModelError


@dataclass
class TrainerState:
    """Everything needed to resume training a layer.

    Attributes
    ----------
    params : CRBMParams
    velocity : dict of str -> ndarray
        Momentum buffers, same shapes as the parameters.
    epoch : int
        Epochs completed.
    rng_state : dict
        ``numpy.random.Generator.bit_generator.state``.
    recon_history : list of float
        Mean reconstruction error of every completed epoch.
    """

    params: CRBMParams
    velocity: dict
    epoch: int
    rng_state: dict
    recon_history: list

    def snapshot(self) -> "TrainerState":
        """A deep copy (taken at each epoch start for Ctrl-C)."""
        return TrainerState(self.params.copy(), {k: v.copy() for k, v in self.velocity.items()},
                            self.epoch, json.loads(json.dumps(self.rng_state)),
                            list(self.recon_history))


def save_checkpoint(path: Path, state: TrainerState, config: dict) -> Path:
    """Write ``state`` atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"param.{k}": v for k, v in state.params.arrays().items()}
    arrays.update({f"velocity.{k}": v for k, v in state.velocity.items()})
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, epoch=np.int64(state.epoch), rng_state=json.dumps(state.rng_state),
             recon_history=np.asarray(state.recon_history, dtype=np.float64),
             config=json.dumps(config, sort_keys=True), visible=state.params.visible, **arrays)
    tmp.replace(path)
    return path


def load_checkpoint(path: Path, config: dict) -> TrainerState:
    """Read a checkpoint; its config must equal ``config`` except ``epochs``.

    Raises
    ------
    ModelError
        If the file is unreadable or was written with other hyperparameters.
    """
    path = Path(path)
    try:
        with np.load(path) as f:
            saved = json.loads(str(f["config"]))
            params = CRBMParams(**{k: f[f"param.{k}"] for k in ("W", "A", "B", "b_v", "b_h")},
                                visible=str(f["visible"]))
            velocity = {k: f[f"velocity.{k}"] for k in ("W", "A", "B", "b_v", "b_h")}
            state = TrainerState(params, velocity, int(f["epoch"]),
                                 json.loads(str(f["rng_state"])),
                                 [float(x) for x in f["recon_history"]])
    except (OSError, KeyError, ValueError) as exc:
        raise ModelError(f"checkpoint {path} is unreadable ({exc})",
                         hint="delete it and train without --resume") from None
    differing = sorted(k for k in set(saved) | set(config)
                       if k != "epochs" and saved.get(k) != config.get(k))
    if differing:
        raise ModelError(f"checkpoint {path} was written with other settings: {differing}",
                         hint="resume with the original options, or train without --resume")
    return state
