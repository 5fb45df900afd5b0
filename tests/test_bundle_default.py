"""The bundled default model (controller/default_bundle): verifies, loads, steps, fills in.

Fill-in is checked on synthetic test data (a fresh `synthesize` recording,
not the training data) against the scipy CG reference, using the exact
(float16-stored) layer-1 weights read back from ``fillin.onnx``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from controller.bundle import load_bundle
from controller.runtime_model import RuntimeModel
from model_export.crbm import dynamic_biases, free_energy
from model_export.fillin import free_energy_fill
from model_export.params import CRBMParams
from model_export.synth import synthesize
from helpers.models import FE_TOL

DEFAULT = Path(__file__).resolve().parents[1] / "controller" / "default_bundle"


@pytest.fixture(scope="module")
def bundle():
    return load_bundle(DEFAULT)


def test_default_bundle_is_the_recipes(bundle):
    """The bundle is what `make bundle` (model_export/recipe.py) builds: dims, command, data.

    The paper's architecture: 2 layers, 600/600 hidden, order 12, K = 30.
    """
    from model_export import recipe
    args = recipe.TRAIN_ARGS
    hidden = int(args[args.index("--hidden") + 1])
    assert (bundle.layers, bundle.hidden, bundle.order, bundle.order2, bundle.gibbs) == \
        (2, (hidden, hidden), 12, 12, 30) and hidden == 600
    m = bundle.manifest
    assert m["model_sha256"] and m["weights_dtype"] == "float16"
    assert set(m["graphs"]) == {"generate", "generate_int8", "fillin"}
    assert m["generation"] == {"final": "sample"}
    assert m["training"]["command"] == ("vpigeon train --data build/bundle/train.npz --out "
                                        "build/bundle/model " + " ".join(args))
    frames, seed = recipe.TRAIN_DATA
    assert m["training"]["data_sources"] == [f"synth:seed={seed},frames={frames}"]
    assert m["training"]["code_commit"]


def test_the_recipes_training_data_reproduces_the_bundles_hash(bundle):
    """The synthetic pigeon still makes the data the bundle was trained on (a few seconds)."""
    from model_export import recipe
    assert bundle.manifest["training_data_sha256"] == recipe.TRAINING_DATA_SHA256
    assert recipe.training_data_sha256() == recipe.TRAINING_DATA_SHA256


@pytest.mark.parametrize("precision", ["float32", "int8"])
def test_default_bundle_generates_finite_plausible_frames(bundle, precision):
    rt = RuntimeModel(bundle, precision=precision)
    rt.reset(1)
    frames = np.zeros((240, 24), np.float32)
    for t in range(240):
        rt.step_generate(frames[t])
    z = (frames - bundle.norm_mean) / bundle.norm_std
    assert np.all(np.isfinite(z)) and np.abs(z).max() < 20
    assert frames.std(axis=0).max() > 0            # it moves


def layer1_from_graph(path: Path) -> CRBMParams:
    inits = {i.name: numpy_helper.to_array(i).astype(np.float64) for i in onnx.load(path).graph.initializer}
    ab, bvh, W = inits["layer1.AB_stored"], inits["layer1.b_vh_stored"][0], inits["layer1.W_stored"]
    V = W.shape[0]
    return CRBMParams(W=W, A=ab[:, :V], B=ab[:, V:], b_v=bvh[:V], b_h=bvh[V:])


def test_default_fillin_matches_scipy_cg_on_synthetic_test_data(bundle):
    l1 = layer1_from_graph(bundle.graph_path("fillin"))
    data = synthesize(400, seed=20261213).data
    rt = RuntimeModel(bundle)
    known = np.arange(24) < 12                                  # both feet missing
    norm = (data.frames - bundle.norm_mean) / bundle.norm_std
    out = np.zeros(24, np.float32)
    starts = set(int(s) for s in data.sequence_starts)
    checked = 0
    for t in range(12, 400, 13):
        if any(t - k in starts for k in range(0, 12)):
            continue                                             # history crosses a sequence start
        history = data.frames[t - 12:t][::-1]
        rt.reset(0, history)
        partial = np.where(known, data.frames[t], np.nan)
        rt.step_fillin(partial, known, out)
        v_past = norm[t - 12:t][::-1].astype(np.float32).astype(np.float64)
        bv, bh = dynamic_biases(l1, v_past.reshape(1, -1))
        ref = free_energy_fill(l1, bv, bh, np.where(known, norm[t], v_past[0])[None], known, gtol=1e-9)
        assert np.abs(out - (ref[0] * bundle.norm_std + bundle.norm_mean)).max() <= 0.1, t
        got = (out.astype(np.float64) - bundle.norm_mean) / bundle.norm_std
        assert free_energy(l1, got[None], bv, bh)[0] <= free_energy(l1, ref, bv, bh)[0] + FE_TOL, t
        checked += 1
    assert checked >= 10
