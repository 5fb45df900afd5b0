"""vpigeon evaluate --bundle (through RuntimeModel) and the model_export CLI's refusals."""

import json
import shutil

import numpy as np
import pytest

from vpigeon import cli


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalbundle")
    assert cli.main(["synth", "--frames", "900", "--seed", "3", "--out", str(root / "train.npz")]) == 0
    assert cli.main(["synth", "--frames", "700", "--seed", "4", "--out", str(root / "test.npz")]) == 0
    assert cli.main(["train", "--data", str(root / "train.npz"), "--out", str(root / "model"),
                     "--layers", "2", "--hidden", "10", "--order", "3", "--epochs", "2", "--cd", "1",
                     "--no-baselines", "--no-progress"]) == 0
    assert cli.main(["export", "--model", str(root / "model"), "--out", str(root / "bundle"),
                     "--int8", "--quiet"]) == 0
    return root


def _evaluate_bundle(root, bundle, out, *extra):
    return cli.main(["evaluate", "--bundle", str(bundle), "--data", str(root / "test.npz"),
                     "--out", str(out), "--seeds", "2", "--seconds", "2", "--max-frames", "40",
                     "--quiet", *extra])


def test_evaluate_bundle_measures_realism_and_fillin(made):
    out = made / "nested" / "eval"                                 # parents are created
    assert _evaluate_bundle(made, made / "bundle", out) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["bundle"] == str(made / "bundle") and report["precision"] == "int8"
    one = report["fill_in"]["one_step_mm"]
    assert set(one) == {"fillin_onnx", "last"} and report["fill_in"]["one_step_frames"] == 40
    assert all(v["mean"] > 0 for v in one.values())
    realism = report["realism"]
    assert realism["settings"]["seeds"] == 2 and realism["settings"]["seconds"] == 2.0
    assert len(realism["mean_turn_rate_deg_s"]) == 2
    for key in ("turn_rate_ks", "speed_ks", "seed_corr_max", "circling", "hold_path_std_mm"):
        assert key in realism, key
    bundle = json.loads((made / "bundle" / "bundle.json").read_text())
    assert report["training_data_sha256"] == bundle["training_data_sha256"]
    assert bundle["training"]["command"].startswith("vpigeon train")
    assert bundle["training"]["data_sources"] == ["synth:seed=3,frames=900"]
    for name in ("report.md", "realism_hist.png"):
        assert (out / name).stat().st_size > 0


def test_bundle_generation_is_the_runtime_models(made):
    """The realism runs are RuntimeModel.step_generate from reset(seed): same frames."""
    from controller.runtime_model import RuntimeModel
    from model_export.eval_bundle import bundle_runs
    from model_export.evaluate import EvalSettings

    rt = RuntimeModel.load(made / "bundle")
    runs = bundle_runs(rt, EvalSettings(seeds=2, seconds=0.5))
    rt.reset(1)
    frame = np.zeros(24, np.float32)
    for t in range(60):
        rt.step_generate(frame)
        np.testing.assert_array_equal(frame.astype(np.float64), runs[1][t])


def test_bundle_without_generation_graph_is_refused(made, tmp_path, capsys):
    broken = tmp_path / "nogen"
    shutil.copytree(made / "bundle", broken)
    manifest = json.loads((broken / "bundle.json").read_text())
    del manifest["graphs"]["generate"]
    (broken / "bundle.json").write_text(json.dumps(manifest))
    assert _evaluate_bundle(made, broken, tmp_path / "e") == 2
    err = capsys.readouterr().err
    assert "error:" in err and "graphs.generate" in err and "hint:" in err


def test_bundle_with_mismatched_dims_is_refused(made, tmp_path, capsys):
    broken = tmp_path / "dims"
    shutil.copytree(made / "bundle", broken)
    manifest = json.loads((broken / "bundle.json").read_text())
    manifest["dims"]["hidden"] = [11, 10]
    (broken / "bundle.json").write_text(json.dumps(manifest))
    assert _evaluate_bundle(made, broken, tmp_path / "e") == 2
    err = capsys.readouterr().err
    assert "error:" in err and "hint:" in err and "Traceback" not in err


def test_other_frame_rate_warns_and_fps_resamples(made, tmp_path, caplog):
    assert cli.main(["convert", str(made / "test.npz"), "--fps", "60",
                     "--out", str(tmp_path / "t60.npz")]) == 0
    args = ["evaluate", "--bundle", str(made / "bundle"), "--data", str(tmp_path / "t60.npz"),
            "--seeds", "1", "--seconds", "1", "--max-frames", "10", "--quiet"]
    with caplog.at_level("WARNING"):
        assert cli.main(args + ["--out", str(tmp_path / "e1")]) == 0
    assert any("60 fps" in r.getMessage() and "--fps 120" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING"):
        assert cli.main(args + ["--fps", "120", "--out", str(tmp_path / "e2")]) == 0
    assert not any("fps" in r.getMessage() for r in caplog.records)
    assert json.loads((tmp_path / "e2" / "report.json").read_text())["data_fps"] == 120.0


def test_test_data_too_short_says_how_many_frames(made, tmp_path, capsys):
    assert cli.main(["synth", "--frames", "3", "--seed", "9", "--out", str(tmp_path / "s.npz")]) == 0
    code = cli.main(["evaluate", "--bundle", str(made / "bundle"), "--data", str(tmp_path / "s.npz"),
                     "--out", str(tmp_path / "e"), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "at least" in err and "frames" in err and "hint:" in err


def test_resume_without_checkpoint_is_an_error(made, tmp_path, capsys):
    code = cli.main(["train", "--data", str(made / "train.npz"), "--out", str(tmp_path / "fresh"),
                     "--hidden", "4", "--order", "2", "--epochs", "1", "--resume", "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "no checkpoint" in err and "without --resume" in err


@pytest.mark.parametrize("command", ["train", "export", "evaluate"])
def test_out_that_is_a_file_is_an_error(made, tmp_path, capsys, command):
    target = tmp_path / "taken"
    target.write_text("not a folder")
    args = {"train": ["train", "--data", str(made / "train.npz"), "--hidden", "4", "--order", "2",
                      "--epochs", "1", "--no-progress"],
            "export": ["export", "--model", str(made / "model"), "--quiet"],
            "evaluate": ["evaluate", "--bundle", str(made / "bundle"), "--data",
                         str(made / "test.npz"), "--quiet"]}[command]
    assert cli.main(args + ["--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "hint:" in err and "Traceback" not in err
    assert target.read_text() == "not a folder"


def test_export_final_mean_is_recorded_and_differs(made, tmp_path):
    """Training records the default end of the Gibbs chain (sample); export can override it."""
    assert json.loads((made / "model" / "model.json").read_text())["generation"] == {"final": "sample"}
    assert json.loads((made / "bundle" / "bundle.json").read_text())["generation"] == {"final": "sample"}
    out = tmp_path / "mean"
    assert cli.main(["export", "--model", str(made / "model"), "--out", str(out), "--final", "mean",
                     "--quiet"]) == 0
    assert json.loads((out / "bundle.json").read_text())["generation"] == {"final": "mean"}
    from controller.runtime_model import RuntimeModel
    frames = []
    for path in (made / "bundle", out):
        rt = RuntimeModel.load(path, precision="float32")
        rt.reset(3)
        frame = np.zeros(24, np.float32)
        for _ in range(5):
            rt.step_generate(frame)
        frames.append(frame.copy())
    assert np.all(np.isfinite(frames[1])) and not np.allclose(frames[0], frames[1])


def test_train_and_evaluate_read_bvh_with_units_and_up(tmp_path, caplog):
    """--bvh-units/--bvh-up reach the importer from train and evaluate (here: a wrong unit warns)."""
    from model_export import synth
    bvh = tmp_path / "s.bvh"
    synth.write_exports(synth.synthesize(600, seed=5), bvh_path=bvh)
    segments = "body=body,head=head,left_foot=left_foot,right_foot=right_foot"
    with caplog.at_level("WARNING"):
        assert cli.main(["train", "--data", str(bvh), "--segments", segments, "--bvh-units", "mm",
                         "--bvh-up", "y", "--out", str(tmp_path / "m"), "--hidden", "4", "--order",
                         "2", "--epochs", "1", "--cd", "1", "--no-baselines", "--no-progress"]) == 0
    assert any("body-to-foot distance" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING"):
        assert cli.main(["evaluate", "--model", str(tmp_path / "m"), "--data", str(bvh),
                         "--segments", segments, "--bvh-units", "m", "--out", str(tmp_path / "e"),
                         "--quiet"]) == 2                    # no baselines: refused, after loading
    assert not any("body-to-foot distance" in r.getMessage() for r in caplog.records)
