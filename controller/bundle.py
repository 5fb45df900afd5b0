"""Load and verify a runtime bundle (``vpigeon export``; docs/bundle.md).

Verification refuses, with a :class:`~vpigeon.errors.BundleError` that names
the file and the key, a bundle that is incomplete (missing or truncated
file), corrupt (sha256 mismatch), of an unknown format or schema version,
with a value of the wrong type or out of range (:data:`MANIFEST_RULES`: e.g.
``"fps": 0``, ``"files": "x"``, NaN in ``norm``), or whose dims do not fit the
rig (24 visible dims, 4 segments) or each other. :func:`load_bundle` is the
one validator: ``vpigeon bundle check``, ``vpigeon run`` and
``RuntimeModel.load`` all go through it.
This module must not import ``model_export``.
"""

from __future__ import annotations

import hashlib
import json
import re
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from vpigeon.errors import BundleError
from vpigeon.values import Check, Invalid, Mapping, Maybe, Num, Seq, Text, shown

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
        manifest = json.loads(path.read_bytes())
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError, nesting
        _fail(path, f"not valid JSON ({type(exc).__name__}: {exc}); the file is truncated or corrupt")
    except OSError as exc:
        _fail(path, f"cannot read it ({exc.strerror or exc})")
    if not isinstance(manifest, dict) or manifest.get("format") != BUNDLE_FORMAT:
        _fail(path, f"key 'format' is {manifest.get('format') if isinstance(manifest, dict) else None!r}, "
              f"expected {BUNDLE_FORMAT!r}")
    version = manifest.get("schema_version")
    if type(version) is not int or version not in SUPPORTED_SCHEMA_VERSIONS:
        _fail(path, f"key 'schema_version' is {version!r}; this vpigeon reads {SUPPORTED_SCHEMA_VERSIONS}",
              hint="re-export the bundle with this version's `vpigeon export`, or upgrade vpigeon")
    check_manifest(path, manifest)
    return manifest


def _rel_file(name: str) -> bool:
    """A relative path inside the bundle directory (no ``..``, not absolute)."""
    parts = PurePosixPath(name).parts
    return bool(parts) and not name.startswith("/") and ".." not in parts and "\\" not in name


_FILE = Check(Text(255, non_empty=True), _rel_file, "a relative file name inside the bundle directory")
_OBJ = Mapping()
#: dotted key -> (rule, required); ``*`` stands for every key of that object
MANIFEST_RULES = {
    "opset": (Num(1, 1000, integer=True), True),
    "ir_version": (Num(1, 1000, integer=True), True),
    "layers": (Num(1, 2, integer=True), True),
    "fps": (Num(1, 1000), False),
    "dims": (_OBJ, True),
    "dims.n_visible": (Num(1, 10_000, integer=True), True),
    "dims.hidden": (Seq(Num(1, 16_384, integer=True), 1, 2), True),
    "dims.order": (Num(1, 1000, integer=True), True),
    "dims.order2": (Maybe(Num(0, 1000, integer=True)), True),
    "dims.gibbs": (Num(1, 10_000, integer=True), True),
    "dims.fillin_iters": (Maybe(Num(0, 10_000, integer=True)), False),
    "segments": (Seq(Text(64), 1, 16), True),
    "norm": (_OBJ, True),
    "norm.mean": (Seq(Num(), N_VISIBLE), True),
    "norm.std": (Seq(Num(0, lo_open=True), N_VISIBLE), True),
    "graphs": (_OBJ, True),
    "graphs.*": (_OBJ, True),
    "graphs.*.file": (_FILE, True),
    "seed": (_OBJ, True),
    "seed.file": (_FILE, True),
    "files": (_OBJ, True),
    "files.*": (_OBJ, True),
    "files.*.sha256": (Check(Text(64), lambda v: re.fullmatch("[0-9a-f]{64}", v) is not None,
                             "a sha256 digest (64 lower-case hex digits)"), True),
    "files.*.bytes": (Num(0, 2**40, integer=True), True),
}


def check_manifest(path: Path, manifest: dict) -> None:
    """Every value ``load_bundle`` and the runtime use has its type and range (:data:`MANIFEST_RULES`).

    Raises BundleError naming ``path`` and the dotted key. The one check of a
    manifest: ``vpigeon bundle check``, ``vpigeon run`` and ``RuntimeModel.load``
    all come through :func:`load_bundle`.
    """
    for key, (rule, required) in MANIFEST_RULES.items():
        for name, value in _values(manifest, key.split(".")):
            if value is _ABSENT:
                if required:
                    _fail(path, f"key {name!r} is missing")
                continue
            try:
                rule(value)
            except Invalid as exc:
                _fail(path, f"key {name!r} must be {exc}, got {shown(value)}")
    for name in manifest["files"]:
        if not _rel_file(name):
            _fail(path, f"key 'files' lists {shown(name)}, which is not a relative file name inside the bundle")
    for graph in ("generate", "fillin"):
        if graph not in manifest["graphs"]:
            _fail(path, f"key 'graphs.{graph}' is missing")
    unknown = set(manifest["graphs"]) - {"generate", "fillin", "generate_int8"}
    if unknown:
        _fail(path, f"key 'graphs' names unknown graphs {sorted(unknown)}")


_ABSENT = object()


def _values(obj, parts: list[str], prefix: str = ""):
    """``(dotted name, value or _ABSENT)`` for a key path; ``*`` expands over an object's keys.

    Parents are checked before children (the rule table lists them first), so
    every parent met here is an object.
    """
    head, rest = parts[0], parts[1:]
    names = list(obj) if head == "*" else [head]
    for name in names:
        full = f"{prefix}{name}"
        value = obj.get(name, _ABSENT)
        if not rest:
            yield full, value
        elif value is not _ABSENT:
            yield from _values(value, rest, full + ".")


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
    """The dims (types and ranges checked by :func:`check_manifest`) and their consistency."""
    d = manifest["dims"]
    dims = {"layers": manifest["layers"], "n_visible": d["n_visible"], "hidden": tuple(d["hidden"]),
            "order": d["order"], "order2": d["order2"] or 0, "gibbs": d["gibbs"]}
    if dims["n_visible"] != N_VISIBLE:
        _fail(path, f"key 'dims.n_visible' is {dims['n_visible']}; the rig's representation has {N_VISIBLE}")
    if len(dims["hidden"]) != dims["layers"]:
        _fail(path, f"keys 'layers'={dims['layers']} and 'dims.hidden'={list(dims['hidden'])} disagree")
    if (dims["layers"] == 2) != (dims["order2"] > 0):
        _fail(path, f"key 'dims' has impossible values {d}")
    if tuple(manifest["segments"]) != SEGMENTS:
        _fail(path, f"key 'segments' is {manifest['segments']}, expected {list(SEGMENTS)}")
    return dims


def _norm(manifest: dict) -> tuple[np.ndarray, np.ndarray]:
    """``mean (V,)``, ``std (V,)`` float64 (finite, std > 0: checked by :func:`check_manifest`)."""
    return (np.asarray(manifest["norm"]["mean"], dtype=np.float64),
            np.asarray(manifest["norm"]["std"], dtype=np.float64))


def _seed(directory: Path, manifest: dict, dims: dict) -> tuple[np.ndarray, np.ndarray]:
    path = directory / manifest["seed"]["file"]
    try:
        with np.load(path, allow_pickle=False) as z:
            v_past = np.array(z["v_past"], dtype=np.float32)
            h1_past = (np.array(z["h1_past"], dtype=np.float32) if dims["layers"] == 2
                       else np.zeros((0, dims["hidden"][0]), np.float32))
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        _fail(path, f"cannot read the seed history ({type(exc).__name__}: {exc})")
    want_v = (dims["order"], dims["n_visible"])
    want_h = (dims["order2"], dims["hidden"][0])
    if v_past.shape != want_v or h1_past.shape != want_h:
        _fail(path, f"v_past/h1_past have shapes {v_past.shape}/{h1_past.shape}, expected {want_v}/{want_h}")
    if not (np.all(np.isfinite(v_past)) and np.all(np.isfinite(h1_past))):
        _fail(path, "the seed history v_past/h1_past holds NaN or infinite values")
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
    mean, std = _norm(manifest)
    verify_files(directory, manifest)
    v_past, h1_past = _seed(directory, manifest, dims)
    return Bundle(path=directory, manifest=manifest, layers=dims["layers"], n_visible=dims["n_visible"],
                  order=dims["order"], hidden=dims["hidden"], order2=dims["order2"], gibbs=dims["gibbs"],
                  fps=float(manifest.get("fps", 120.0)), norm_mean=mean, norm_std=std,
                  seed_v_past=v_past, seed_h1_past=h1_past)
