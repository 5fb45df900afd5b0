"""End to end: vpigeon synth -> train (tiny) -> evaluate; report.json follows docs/report-schema.md."""

import json

import numpy as np
import pytest

from model_export.params import load_model
from vpigeon import cli


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    assert cli.main(["synth", "--frames", "900", "--seed", "3", "--out", str(root / "train.npz")]) == 0
    assert cli.main(["synth", "--frames", "600", "--seed", "4", "--out", str(root / "test.npz")]) == 0
    args = ["train", "--data", str(root / "train.npz"), "--out", str(root / "model"),
            "--layers", "2", "--hidden", "12", "--order", "3", "--epochs", "3", "--cd", "1",
            "--seed", "1", "--no-progress"]
    assert cli.main(args) == 0
    return root, args


def test_train_writes_model_metadata_and_baselines(trained):
    root, _ = trained
    model = load_model(root / "model")
    meta = json.loads((root / "model" / "model.json").read_text())
    assert model.n_layers == 2 and model.layer1.order == 3 and model.layer2.n_hidden == 12
    assert len(meta["data_hash"]) == 64 and meta["epochs_done"] == [3, 3]
    assert meta["versions"]["numpy"] == np.__version__ and meta["fps"] == 120.0
    # the original CRBM code's rates and hidden-bias init are the defaults (docs/results.md)
    assert meta["hyperparameters"][0]["lr_A"] == 1e-3
    assert meta["hyperparameters"][0]["hidden_bias_init"] == -1.0
    assert meta["command"].startswith("vpigeon train") and "code_commit" in meta
    for name in ("baselines/ar.npz", "baselines/nn.npz", "baselines/rbm/model.npz",
                 "checkpoint-layer1.npz", "checkpoint-layer2.npz"):
        assert (root / "model" / name).is_file(), name


def test_resume_of_a_finished_run_reproduces_the_model(trained):
    root, args = trained
    before = load_model(root / "model").layer2.W.copy()
    assert cli.main(args + ["--resume", "--no-baselines"]) == 0
    np.testing.assert_array_equal(load_model(root / "model").layer2.W, before)


def test_evaluate_writes_report_in_the_documented_schema(trained):
    root, _ = trained
    out = root / "eval"
    assert cli.main(["evaluate", "--model", str(root / "model"), "--data", str(root / "test.npz"),
                     "--out", str(out), "--trials", "2", "--horizon", "4", "--nstep-starts", "6",
                     "--nstep-trials", "1", "--max-frames", "150", "--gen-frames", "240",
                     "--seeds", "2", "--seconds", "8", "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    for model in ("data", "crbm2", "ar"):
        for phase in ("hold", "thrust"):
            assert set(report["head_bob"][model][phase]) == {"path_length", "yaw"}
    one = report["fill_in"]["one_step_mm"]
    assert set(one) == {"last", "nn", "ar", "rbm1", "rbm2", "crbm1_fe", "crbm1_gibbs", "crbm2_gibbs"}
    assert one["crbm2_gibbs"]["trials"] == 2 and one["crbm1_fe"]["trials"] == 1
    assert all(v["mean"] > 0 for v in one.values())
    beats = report["fill_in"]["beats_last"]
    assert beats == [k for k in one if k != "last" and one[k]["mean"] < one["last"]["mean"]]
    assert all(len(c) == 4 for c in report["fill_in"]["n_step_mm"].values())
    assert "last" in report["fill_in"]["n_step_mm"]
    assert set(report["head_bob_detection"]["path_length"]) == {"precision", "recall", "frames"}
    realism = report["realism"]
    for key in ("turn_rate_ks", "speed_ks", "seed_corr_max", "circling"):
        assert key in realism, key
    assert set(realism["turn_rate_median_deg_s"]) == {"data", "model"}
    assert 0.0 <= realism["turn_rate_ks"] <= 1.0 and isinstance(realism["circling"], bool)
    assert len(realism["mean_turn_rate_deg_s"]) == 2
    text = (out / "report.md").read_text()
    assert "Realism" in text and "Copy last frame" in text
    for name in ("report.md", "fig3_headbob.png", "fig5_nstep.png", "fig5_nstep.json",
                 "realism_hist.png"):
        assert (out / name).stat().st_size > 0, name


def test_train_on_a_file_without_enough_frames_names_the_problem(tmp_path, capsys):
    assert cli.main(["synth", "--frames", "40", "--seed", "3", "--out", str(tmp_path / "t.npz")]) == 0
    code = cli.main(["train", "--data", str(tmp_path / "t.npz"), "--out", str(tmp_path / "m"),
                     "--order", "50", "--hidden", "4", "--epochs", "1", "--no-progress"])
    assert code == 2
    assert "past frames" in capsys.readouterr().err
