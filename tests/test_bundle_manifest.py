"""bundle.json values (issue 15 item 7): one validator refuses them in `bundle check`, `RuntimeModel.load` and `run`.

Before: ``"fps": 0`` passed ``bundle check`` and ``run`` died of a
ZeroDivisionError; ``"files": "x"`` was an AttributeError in both.
"""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from controller.bundle import load_bundle
from controller.runtime_model import RuntimeModel
from vpigeon import cli
from vpigeon.errors import BundleError

NAN = float("nan")


def _set(path, value):
    """Set the value at a dotted key (or a tuple of keys, for names with dots)."""
    def edit(m):
        *parents, last = path.split(".") if isinstance(path, str) else path
        for p in parents:
            m = m[p]
        m[last] = value
    return edit


def _drop(path: str):
    def edit(m):
        *parents, last = path.split(".")
        for p in parents:
            m = m[p]
        del m[last]
    return edit


# (edit of bundle.json, the key the error must name)
CASES = [
    (_set("fps", 0), "'fps'"),
    (_set("fps", -120.0), "'fps'"),
    (_set("fps", NAN), "'fps'"),
    (_set("fps", "120"), "'fps'"),
    (_set("fps", 1e9), "'fps'"),
    (_set("files", "x"), "'files'"),
    (_set(("files", "seed.npz"), "x"), "'files.seed.npz'"),
    (_set(("files", "seed.npz", "bytes"), "30464"), "'files.seed.npz.bytes'"),
    (_set(("files", "seed.npz", "sha256"), 5), "'files.seed.npz.sha256'"),
    (_set(("files", "../../etc/passwd"), {"sha256": "0" * 64, "bytes": 1}), "'../../etc/passwd'"),
    (_set("graphs", "x"), "'graphs'"),
    (_set("graphs.generate", "generate.onnx"), "'graphs.generate'"),
    (_set("graphs.generate.file", 5), "'graphs.generate.file'"),
    (_set("graphs.fillin.file", "/etc/passwd"), "'graphs.fillin.file'"),
    (_drop("graphs.fillin"), "graphs.fillin"),
    (_set("norm", "x"), "'norm'"),
    (_set("norm.mean", ["a"] * 24), "'norm.mean'"),
    (_set("norm.mean", [NAN] * 24), "'norm.mean'"),
    (_set("norm.std", [1.0] * 23 + [0.0]), "'norm.std'"),
    (_set("norm.std", [1.0] * 23), "'norm.std'"),
    (_set("dims", "x"), "'dims'"),
    (_set("dims.hidden", "16"), "'dims.hidden'"),
    (_set("dims.hidden", [16, 20, 30]), "'dims.hidden'"),
    (_set("dims.hidden", [10**9, 20]), "'dims.hidden'"),
    (_set("dims.order", 1.5), "'dims.order'"),
    (_set("dims.order", True), "'dims.order'"),
    (_set("dims.gibbs", 10**9), "'dims.gibbs'"),
    (_drop("dims.gibbs"), "'dims.gibbs'"),
    (_set("layers", "2"), "'layers'"),
    (_set("opset", "17"), "'opset'"),
    (_set("seed", "seed.npz"), "'seed'"),
    (_drop("seed.file"), "'seed.file'"),
    (_set("segments", "body"), "'segments'"),
    (_set("schema_version", True), "'schema_version'"),
]


@pytest.fixture
def bundle_copy(rig_bundle, tmp_path):
    dst = tmp_path / "b"
    shutil.copytree(rig_bundle, dst)
    return dst


def _edit(path, edit):
    manifest = json.loads((path / "bundle.json").read_text())
    edit(manifest)
    (path / "bundle.json").write_text(json.dumps(manifest))  # NaN is written as NaN, as a buggy tool might


@pytest.mark.parametrize("edit, key", CASES, ids=[f"{i}-{k}" for i, (_, k) in enumerate(CASES)])
def test_bad_manifest_values_are_refused_everywhere_naming_the_key(bundle_copy, edit, key, capsys):
    _edit(bundle_copy, edit)
    with pytest.raises(BundleError) as err:
        load_bundle(bundle_copy)
    assert key in str(err.value) and "bundle.json" in str(err.value), str(err.value)
    with pytest.raises(BundleError, match="bundle.json"):
        RuntimeModel.load(bundle_copy)
    assert cli.main(["bundle", "check", str(bundle_copy)]) == 2
    out = capsys.readouterr().err
    assert "error:" in out and key.strip("'") in out and "hint:" in out


def test_deeply_nested_or_non_utf8_manifest_is_refused(bundle_copy):
    (bundle_copy / "bundle.json").write_text("[" * 100_000)
    with pytest.raises(BundleError, match="not valid JSON"):
        load_bundle(bundle_copy)
    (bundle_copy / "bundle.json").write_bytes(b'{"format": "\xff"}')
    with pytest.raises(BundleError, match="not valid JSON"):
        load_bundle(bundle_copy)


def _rewrite_seed(path, v_past):
    with np.load(path / "seed.npz") as z:
        fields = dict(z)
    fields["v_past"] = v_past(fields["v_past"])
    np.savez(path / "seed.npz", **fields)
    data = (path / "seed.npz").read_bytes()
    _edit(path, _set(("files", "seed.npz"), {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}))


def test_non_finite_seed_history_is_refused(bundle_copy):
    _rewrite_seed(bundle_copy, lambda v: np.where(np.arange(v.size).reshape(v.shape) == 3, np.nan, v))
    with pytest.raises(BundleError, match="seed.npz.*NaN"):
        load_bundle(bundle_copy)


def test_a_good_bundle_still_loads_and_checks(rig_bundle, capsys):
    b = load_bundle(rig_bundle)
    assert b.fps == 120.0 and b.norm_std.shape == (24,) and np.all(b.norm_std > 0)
    assert cli.main(["bundle", "check", str(rig_bundle)]) == 0
    assert "all sha256 verified" in capsys.readouterr().out
