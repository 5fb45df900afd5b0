"""Load and verify a runtime bundle (``vpigeon export``; docs/bundle.md).

Verification refuses, with a :class:`~vpigeon.errors.BundleError` that names
the file and the key, a bundle that is incomplete (missing or truncated
file), corrupt (sha256 mismatch), of an unknown format or schema version, or
whose dims do not fit the rig (24 visible dims, 4 segments) or each other.
This module must not import ``model_export``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vpigeon.errors import BundleError

BUNDLE_FORMAT = "vpigeon-bundle"
#: schema versions this runtime understands
SUPPORTED_SCHEMA_VERSIONS = (1,)
N_VISIBLE = 24
SEGMENTS = ("body", "head", "left_foot", "right_foot")


@dataclass(frozen=True)
class Bundle:
    """A verified bundle.

    Attributes
    ----------
    path : Path
        The bundle directory.
    manifest : dict
        Contents of bundle.json.
    layers : int
        1 or 2.
    n_visible, order : int
        V (24) and N.
    hidden : tuple of int
        (H1,) or (H1, H2).
    order2 : int
        N2 (0 for a 1-layer bundle).
    gibbs : int
        K, Gibbs iterations per generated frame (rows of the noise input ``u``).
    fps : float
    norm_mean, norm_std : ndarray of shape (V,)
        float64 normalisation.
    seed_v_past : ndarray of shape (N, V)
        float32 normalised, lag 1 first.
    seed_h1_past : ndarray of shape (N2, H1)
        float32, lag 1 first (``(0, H1)`` for 1 layer).
    """

    path: Path
    manifest: dict
    layers: int
    n_visible: int
    order: int
    hidden: tuple
    order2: int
    gibbs: int
    fps: float
    norm_mean: np.ndarray
    norm_std: np.ndarray
    seed_v_past: np.ndarray
    seed_h1_past: np.ndarray

    def graph_path(self, name: str) -> Path:
        """Path of graph ``name`` ("generate", "fillin", optional "generate_int8")."""
        return self.path / self.manifest["graphs"][name]["file"]

    def has_graph(self, name: str) -> bool:
        return name in self.manifest["graphs"]

    def summary(self) -> str:
        """A few human-readable lines about the bundle."""
        m = self.manifest
        size = sum(f["bytes"] for f in m["files"].values())
        return "\n".join([
            f"bundle {self.path}: schema {m['schema_version']}, vpigeon {m.get('project_version')}",
            f"  model: {self.layers} layer(s), V={self.n_visible}, hidden={list(self.hidden)}, "
            f"order={self.order}, order2={self.order2}, gibbs={self.gibbs}, "
            f"fill-in CG iterations={m['dims'].get('fillin_iters')}",
            f"  fps={self.fps:g}, segments={','.join(m['segments'])}, weights={m.get('weights_dtype')}, "
            f"graphs: {', '.join(m['graphs'])}",
            f"  onnx opset {m['opset']}, IR {m['ir_version']}; {len(m['files'])} files, {size / 1e6:.1f} MB, "
            "all sha256 verified",
            f"  training data sha256: {m.get('training_data_sha256')}",
        ])


def _fail(path: Path, message: str, hint: str | None = None) -> None:
    raise BundleError(f"{path}: {message}", hint=hint)


def _read_manifest(directory: Path) -> dict:
    path = directory / "bundle.json"
    if not directory.is_dir():
        _fail(directory, "bundle directory not found")
    if not path.is_file():
        _fail(path, "not found; this is not a bundle directory")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        _fail(path, f"not valid JSON ({exc}); the file is truncated or corrupt")
    if not isinstance(manifest, dict) or manifest.get("format") != BUNDLE_FORMAT:
        _fail(path, f"key 'format' is {manifest.get('format') if isinstance(manifest, dict) else None!r}, "
              f"expected {BUNDLE_FORMAT!r}")
    version = manifest.get("schema_version")
    if version not in SUPPORTED_SCHEMA_VERSIONS:
        _fail(path, f"key 'schema_version' is {version!r}; this vpigeon reads {SUPPORTED_SCHEMA_VERSIONS}",
              hint="re-export the bundle with this version's `vpigeon export`, or upgrade vpigeon")
    for key in ("dims", "files", "graphs", "norm", "segments", "seed", "opset", "ir_version"):
        if key not in manifest:
            _fail(path, f"key {key!r} is missing")
    for graph in ("generate", "fillin"):
        if "file" not in manifest["graphs"].get(graph, {}):
            _fail(path, f"key 'graphs.{graph}.file' is missing")
    unknown = set(manifest["graphs"]) - {"generate", "fillin", "generate_int8"}
    if unknown:
        _fail(path, f"key 'graphs' names unknown graphs {sorted(unknown)}")
    return manifest


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def verify_files(directory: Path, manifest: dict) -> None:
    """Every file in ``manifest['files']`` exists with its size and sha256."""
    for name, entry in manifest["files"].items():
        path = directory / name
        if not path.is_file():
            _fail(path, "listed in bundle.json but missing")
        size = path.stat().st_size
        if size != entry["bytes"]:
            _fail(path, f"has {size} bytes, bundle.json says {entry['bytes']}: the file is truncated or replaced")
        if sha256_file(path) != entry["sha256"]:
            _fail(path, f"sha256 mismatch (bundle.json 'files.{name}.sha256'): the file is corrupt or was edited")
    needed = [g["file"] for g in manifest["graphs"].values()] + [manifest["seed"]["file"]]
    for name in needed:
        if name not in manifest["files"]:
            _fail(directory / "bundle.json", f"file {name!r} is used but has no hash under 'files'")


def _dims(path: Path, manifest: dict) -> dict:
    d = manifest["dims"]
    try:
        dims = {"layers": int(manifest["layers"]), "n_visible": int(d["n_visible"]),
                "hidden": tuple(int(h) for h in d["hidden"]), "order": int(d["order"]),
                "order2": int(d["order2"] or 0), "gibbs": int(d["gibbs"])}
    except (KeyError, TypeError, ValueError) as exc:
        _fail(path, f"key 'dims' is incomplete or not integers ({exc!r})")
    if dims["n_visible"] != N_VISIBLE:
        _fail(path, f"key 'dims.n_visible' is {dims['n_visible']}; the rig's representation has {N_VISIBLE}")
    if dims["layers"] not in (1, 2) or len(dims["hidden"]) != dims["layers"]:
        _fail(path, f"keys 'layers'={dims['layers']} and 'dims.hidden'={list(dims['hidden'])} disagree")
    if min(dims["hidden"] + (dims["order"], dims["gibbs"])) < 1 or (dims["layers"] == 2) != (dims["order2"] > 0):
        _fail(path, f"key 'dims' has impossible values {d}")
    if tuple(manifest["segments"]) != SEGMENTS:
        _fail(path, f"key 'segments' is {manifest['segments']}, expected {list(SEGMENTS)}")
    return dims


def _norm(path: Path, manifest: dict) -> tuple[np.ndarray, np.ndarray]:
    mean = np.asarray(manifest["norm"].get("mean"), dtype=np.float64)
    std = np.asarray(manifest["norm"].get("std"), dtype=np.float64)
    if mean.shape != (N_VISIBLE,) or std.shape != (N_VISIBLE,):
        _fail(path, f"keys 'norm.mean'/'norm.std' have shapes {mean.shape}/{std.shape}, expected ({N_VISIBLE},)")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
        _fail(path, "key 'norm.std' must be finite and positive, 'norm.mean' finite")
    return mean, std


def _seed(directory: Path, manifest: dict, dims: dict) -> tuple[np.ndarray, np.ndarray]:
    path = directory / manifest["seed"]["file"]
    try:
        with np.load(path) as z:
            v_past = np.array(z["v_past"], dtype=np.float32)
            h1_past = (np.array(z["h1_past"], dtype=np.float32) if dims["layers"] == 2
                       else np.zeros((0, dims["hidden"][0]), np.float32))
    except (OSError, ValueError, KeyError) as exc:
        _fail(path, f"cannot read the seed history ({exc})")
    want_v = (dims["order"], dims["n_visible"])
    want_h = (dims["order2"], dims["hidden"][0])
    if v_past.shape != want_v or h1_past.shape != want_h:
        _fail(path, f"v_past/h1_past have shapes {v_past.shape}/{h1_past.shape}, expected {want_v}/{want_h}")
    return v_past, h1_past


def expected_io(bundle: Bundle) -> dict[str, dict[str, tuple]]:
    """The input/output shapes each graph must have, from the bundle's dims."""
    V, N, K, H1 = bundle.n_visible, bundle.order, bundle.gibbs, bundle.hidden[0]
    gen_in = ({"v_past": (N, V), "h1_past": (bundle.order2, H1), "u": (K, bundle.hidden[1])}
              if bundle.layers == 2 else {"v_past": (N, V), "u": (K, H1), "z": (V,)})
    outs = {"v": (V,), "h1": (H1,), "frame": (V,)}
    return {"generate": {**gen_in, **outs}, "generate_int8": {**gen_in, **outs},
            "fillin": {"v_past": (N, V), "partial": (V,), "known": (V,), **outs}}


def check_graph_io(bundle: Bundle, name: str, session) -> None:
    """Refuse a graph whose onnxruntime inputs/outputs differ from the bundle's dims."""
    want = expected_io(bundle)[name]
    got = {a.name: tuple(a.shape) for a in (*session.get_inputs(), *session.get_outputs())}
    if got != want:
        _fail(bundle.graph_path(name), f"inputs/outputs {got} do not match the bundle's dims {want}")


def load_bundle(directory: str | Path) -> Bundle:
    """Read and verify a bundle directory; raises :class:`BundleError` on any problem."""
    directory = Path(directory)
    manifest = _read_manifest(directory)
    json_path = directory / "bundle.json"
    dims = _dims(json_path, manifest)
    mean, std = _norm(json_path, manifest)
    verify_files(directory, manifest)
    v_past, h1_past = _seed(directory, manifest, dims)
    return Bundle(path=directory, manifest=manifest, layers=dims["layers"], n_visible=dims["n_visible"],
                  order=dims["order"], hidden=dims["hidden"], order2=dims["order2"], gibbs=dims["gibbs"],
                  fps=float(manifest.get("fps", 120.0)), norm_mean=mean, norm_std=std,
                  seed_v_past=v_past, seed_h1_past=h1_past)
