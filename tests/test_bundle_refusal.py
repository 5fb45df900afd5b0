"""Bundle export and verification: a good bundle loads; every kind of damage is refused."""

from __future__ import annotations

import json
import shutil

import pytest

from controller.bundle import load_bundle
from controller.runtime_model import RuntimeModel
from model_export.export import export_model
from model_export.params import save_model
from helpers.models import random_model
from vpigeon import cli
from vpigeon.errors import BundleError


@pytest.fixture(scope="module")
def good_bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle") / "b"
    export_model(random_model(), out, weights="float16")
    return out


@pytest.fixture
def bundle_copy(good_bundle, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(good_bundle, dst)
    return dst


def edit_manifest(path, edit):
    manifest = json.loads((path / "bundle.json").read_text())
    edit(manifest)
    (path / "bundle.json").write_text(json.dumps(manifest))


def test_good_bundle_loads_with_summary(good_bundle):
    b = load_bundle(good_bundle)
    assert (b.layers, b.n_visible, b.hidden, b.order, b.order2, b.gibbs) == (2, 24, (16, 20), 12, 12, 30)
    assert b.seed_v_past.shape == (12, 24) and b.seed_h1_past.shape == (12, 16)
    m = b.manifest
    assert m["opset"] == 17 and m["ir_version"] == 8 and m["project_version"]
    assert set(m["files"]) == {"generate.onnx", "fillin.onnx", "seed.npz"}
    assert "all sha256 verified" in b.summary()


def test_truncated_graph_is_refused(bundle_copy):
    path = bundle_copy / "generate.onnx"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(BundleError, match="generate.onnx.*truncated"):
        load_bundle(bundle_copy)


def test_flipped_byte_is_refused_by_hash(bundle_copy):
    path = bundle_copy / "fillin.onnx"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(BundleError, match="fillin.onnx.*sha256 mismatch"):
        load_bundle(bundle_copy)


def test_wrong_hash_in_manifest_is_refused(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["files"]["seed.npz"].update(sha256="0" * 64))
    with pytest.raises(BundleError, match="seed.npz.*sha256"):
        load_bundle(bundle_copy)


@pytest.mark.parametrize("version", [0, 2, "1", None])
def test_unknown_schema_version_is_refused(bundle_copy, version):
    edit_manifest(bundle_copy, lambda m: m.update(schema_version=version))
    with pytest.raises(BundleError, match="schema_version"):
        load_bundle(bundle_copy)


def test_wrong_visible_dims_are_refused(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["dims"].update(n_visible=30))
    with pytest.raises(BundleError, match="n_visible.*30"):
        load_bundle(bundle_copy)


def test_dims_that_disagree_with_the_graphs_are_refused(bundle_copy):
    """Manifest hidden size edited: files verify, but the graphs' shapes do not fit."""
    def edit(m):
        m["dims"]["hidden"] = [16, 21]
    edit_manifest(bundle_copy, edit)
    with pytest.raises(BundleError, match="generate.onnx.*do not match"):
        RuntimeModel.load(bundle_copy)


def test_missing_file_and_bad_json_are_refused(bundle_copy, tmp_path):
    (bundle_copy / "seed.npz").unlink()
    with pytest.raises(BundleError, match="seed.npz.*missing"):
        load_bundle(bundle_copy)
    (bundle_copy / "bundle.json").write_text('{"format": "vpigeon-bundle", "schema_')
    with pytest.raises(BundleError, match="not valid JSON"):
        load_bundle(bundle_copy)
    with pytest.raises(BundleError, match="not found"):
        load_bundle(tmp_path / "nowhere")


def test_norm_with_zero_std_is_refused(bundle_copy):
    edit_manifest(bundle_copy, lambda m: m["norm"].update(std=[0.0] * 24))
    with pytest.raises(BundleError, match="norm.std"):
        load_bundle(bundle_copy)


def test_cli_bundle_check_exit_codes(good_bundle, bundle_copy, capsys):
    assert cli.main(["bundle", "check", str(good_bundle)]) == 0
    assert "and one fill-in step OK" in capsys.readouterr().out
    (bundle_copy / "generate.onnx").write_bytes(b"\0" * 10)
    assert cli.main(["bundle", "check", str(bundle_copy)]) == 2
    err = capsys.readouterr().err
    assert "generate.onnx" in err and "hint:" in err


def test_cli_export_writes_a_checked_bundle(tmp_path, capsys):
    save_model(tmp_path / "model", random_model(layers=1, seed=2))
    assert cli.main(["export", "--model", str(tmp_path / "model"), "--out", str(tmp_path / "b"),
                     "--weights", "float32", "--gibbs", "5", "--fillin-iters", "4"]) == 0
    b = load_bundle(tmp_path / "b")
    assert (b.layers, b.gibbs, b.manifest["dims"]["fillin_iters"], b.manifest["weights_dtype"]) == \
        (1, 5, 4, "float32")
    assert "1 layer(s)" in capsys.readouterr().out


def test_export_refuses_to_overwrite_a_non_bundle(tmp_path):
    (tmp_path / "precious.txt").write_text("keep me")
    with pytest.raises(BundleError, match="not a bundle"):
        export_model(random_model(), tmp_path)
    assert (tmp_path / "precious.txt").read_text() == "keep me"
