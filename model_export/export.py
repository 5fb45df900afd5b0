"""Export a trained model directory as a runtime bundle (docs/bundle.md).

A bundle directory holds:

- ``generate.onnx``: one generation step (2-layer, or 1-layer for a 1-layer model);
- ``fillin.onnx``: free-energy fill-in with layer 1, fixed CG iteration count;
- ``seed.npz``: ``v_past (N, V)`` and ``h1_past (N2, H1)`` float32, lag 1 first,
  normalised, to start generation (from the model's ``seed_history``);
- ``bundle.json``: schema version, dims, fps, normalisation, segment names,
  sha256 and size of every file, the training-data hash, the ONNX opset and IR
  version, the project version.

The files are written to a temporary directory next to ``out_dir`` and
renamed into place, so a crash never leaves a half-written bundle.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import onnx
from tqdm.auto import tqdm

import vpigeon
from model_export.inference import (DEFAULT_GIBBS, generation_final, layer1_hidden_history,
                                    load_model)
from model_export.onnx_graphs import (DEFAULT_FILLIN_ITERS, IR_VERSION, OPSET,
                                      build_fillin, build_generate_1layer, build_generate_2layer)
from vpigeon.errors import BundleError

#: bundle.json "format" and the schema version this exporter writes
BUNDLE_FORMAT = "vpigeon-bundle"
SCHEMA_VERSION = 1
SEGMENTS = ("body", "head", "left_foot", "right_foot")
_WEIGHT_DTYPES = {"float32": np.float32, "float16": np.float16}


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def seed_arrays(model) -> dict[str, np.ndarray]:
    """The generation start state from ``model.seed_history`` (oldest first).

    Returns
    -------
    dict
        ``v_past (N, V)`` float32, lag 1 first; for 2 layers also ``h1_past
        (N2, H1)`` float32, lag 1 first: layer-1 hidden probabilities of the
        last N2 seed frames, driven by the data.
    """
    seed = np.asarray(model.seed_history, dtype=np.float64)
    N = model.layer1.order
    out = {"v_past": seed[-N:][::-1].astype(np.float32)}
    if model.layer2 is not None:
        h1 = layer1_hidden_history(model.layer1, seed)           # (N2, H1), oldest first
        out["h1_past"] = h1[::-1].astype(np.float32)
    return out


def build_graphs(model, gibbs: int = DEFAULT_GIBBS, fillin_iters: int = DEFAULT_FILLIN_ITERS,
                 weights: str = "float16", int8: bool = False,
                 progress: bool = False) -> dict[str, onnx.ModelProto]:
    """``{"generate": ..., "fillin": ...}`` for a 1- or 2-layer model.

    With ``int8`` (2-layer models only) also ``"generate_int8"``: the same step
    with layer 2 in int8, the runtime's fast path (docs/performance.md).
    """
    dtype = _WEIGHT_DTYPES[weights]
    if int8 and model.layer2 is None:
        raise BundleError("--int8 applies to 2-layer models only", hint="drop --int8")
    final = generation_final(model)
    builders = {"generate": (lambda: build_generate_1layer(model, gibbs, dtype)) if model.layer2 is None
                else (lambda: build_generate_2layer(model, gibbs, dtype, final=final)),
                "fillin": lambda: build_fillin(model, fillin_iters, dtype)}
    if int8:
        builders["generate_int8"] = lambda: build_generate_2layer(model, gibbs, dtype, int8=True,
                                                                  final=final)
    graphs = {}
    for name in tqdm(builders, desc="export", unit="graph", disable=not progress, dynamic_ncols=True):
        graphs[name] = builders[name]()
    return graphs


def _graph_io(m: onnx.ModelProto) -> dict:
    def shapes(values):
        return {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim] for v in values}
    return {"inputs": shapes(m.graph.input), "outputs": shapes(m.graph.output)}


def bundle_manifest(model, graphs: dict, files: dict[str, bytes], gibbs: int,
                    fillin_iters: int, weights: str, model_sha256: str) -> dict:
    """The ``bundle.json`` dictionary (see docs/bundle.md for every key)."""
    meta, l1, l2 = model.meta, model.layer1, model.layer2
    return {
        "format": BUNDLE_FORMAT, "schema_version": SCHEMA_VERSION,
        "project_version": vpigeon.__version__, "onnx_version": onnx.__version__,
        "opset": OPSET, "ir_version": IR_VERSION, "layers": model.n_layers,
        "dims": {"n_visible": l1.n_visible, "hidden": [l1.n_hidden] + ([] if l2 is None else [l2.n_hidden]),
                 "order": l1.order, "order2": None if l2 is None else l2.order,
                 "gibbs": gibbs, "fillin_iters": fillin_iters},
        "init_scale": model.init_scale, "fps": float(meta.get("fps", 120.0)),
        "generation": {"final": generation_final(model) if l2 is not None else "mean"},
        "segments": list(meta.get("segments", SEGMENTS)),
        "norm": {"mean": [float(x) for x in model.norm_mean], "std": [float(x) for x in model.norm_std]},
        "weights_dtype": weights,
        "training_data_sha256": meta.get("data_sha256", meta.get("data_hash")),
        "model_sha256": model_sha256,
        "training": {"command": meta.get("command"), "data_sources": meta.get("sources"),
                     "code_commit": meta.get("code_commit")},
        "graphs": {name: {"file": f"{name}.onnx", **_graph_io(m)} for name, m in graphs.items()},
        "seed": {"file": "seed.npz"},
        "files": {name: {"sha256": sha256_bytes(data), "bytes": len(data)} for name, data in files.items()},
    }


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _write_atomically(out_dir: Path, files: dict[str, bytes]) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise BundleError(f"--out {out_dir} exists and is a file, not a bundle folder",
                          hint="choose a new --out folder, or move the file away")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.with_name(out_dir.name + ".tmp-export")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, data in files.items():
        (tmp / name).write_bytes(data)
    if out_dir.exists():
        if not (out_dir / "bundle.json").is_file() and any(out_dir.iterdir()):
            shutil.rmtree(tmp)
            raise BundleError(f"{out_dir} exists and is not a bundle; refusing to overwrite it",
                              hint="choose an empty or new --out directory")
        shutil.rmtree(out_dir)
    tmp.rename(out_dir)


def export_model(model, out_dir: str | Path, gibbs: int = DEFAULT_GIBBS,
                 fillin_iters: int = DEFAULT_FILLIN_ITERS, weights: str = "float16",
                 model_sha256: str | None = None, int8: bool = False,
                 progress: bool = False) -> dict:
    """Write the bundle of ``model`` (a ``CRBMModel``) into ``out_dir``; returns the manifest."""
    if weights not in _WEIGHT_DTYPES:
        raise BundleError(f"unknown weight storage {weights!r}", hint="use float16 or float32")
    if model.layer1.n_visible != len(SEGMENTS) * 6:
        raise BundleError(f"model has {model.layer1.n_visible} visible dims; a rig bundle needs 24")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise BundleError(f"--out {out} exists and is a file, not a bundle folder",
                          hint="choose a new --out folder, or move the file away")
    graphs = build_graphs(model, gibbs, fillin_iters, weights, int8, progress)
    files = {f"{name}.onnx": m.SerializeToString() for name, m in graphs.items()}
    files["seed.npz"] = _npz_bytes(seed_arrays(model))
    manifest = bundle_manifest(model, graphs, files, gibbs, fillin_iters, weights, model_sha256)
    files["bundle.json"] = (json.dumps(manifest, indent=2) + "\n").encode()
    _write_atomically(Path(out_dir), files)
    return manifest


def export_model_dir(model_dir: str | Path, out_dir: str | Path, final: str | None = None,
                     **kwargs) -> dict:
    """Load ``model_dir`` (``vpigeon train --out``) and export it; returns the manifest.

    ``final`` overrides the model's ``generation.final`` (how a 2-layer step
    ends its Gibbs chain).
    """
    model = load_model(model_dir)
    if final is not None:
        model.meta = {**model.meta, "generation": {**model.meta.get("generation", {}), "final": final}}
    npz = Path(model_dir) / "model.npz"
    return export_model(model, out_dir, model_sha256=sha256_bytes(npz.read_bytes()), **kwargs)
