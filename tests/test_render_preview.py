"""`vpigeon preview`: clips from a mocap container and from a runtime bundle; errors."""

from __future__ import annotations

import numpy as np
import pytest

from controller import cli_preview
from controller.kinematics import world_to_representation
from controller.render.headless import egl_available
from controller.render.poses import LocalPart, compose_pose
from conftest import require
from vpigeon.cli import COMMANDS
from vpigeon.errors import RenderError

FPS = 120.0


@pytest.fixture(autouse=True)
def _egl():
    require("Mesa EGL (headless OpenGL 3.3)", egl_available(),
            "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri")


def _walk(frames: int):
    """A bird walking +x at 150 mm/s, head bobbing: world poses (T, 4, 3), (T, 4, 3, 3)."""
    pos, rot = [], []
    for k in range(frames):
        x = 150.0 * k / FPS
        bob = 10.0 * np.sin(2 * np.pi * 2.5 * k / FPS)
        p, r = compose_pose((x, 0.0), 10.0 * k / frames,
                            head=LocalPart((70.0 + bob, 0.0, 84.0), 0.0, 4.0))
        pos.append(p)
        rot.append(r)
    return np.array(pos, float), np.array(rot, float)


@pytest.fixture(scope="module")
def container(tmp_path_factory):
    pos, rot = _walk(90)
    frames, start = world_to_representation(pos, rot)
    path = tmp_path_factory.mktemp("preview") / "walk.npz"
    np.savez(path, format="vpigeon-mocap", version=1, frames=frames,
             mask=np.ones_like(frames, bool), fps=FPS,
             segments=np.array(["body", "head", "left_foot", "right_foot"]),
             sequence_starts=np.array([0]), start_poses=start.as_array()[None], source="test")
    return path


def test_preview_is_registered():
    assert COMMANDS["preview"][0] == "controller.cli_preview"


def test_container_poses_reintegrate_the_world_poses(container):
    fps, poses = cli_preview.container_poses(container, 0)
    pos, rot = _walk(90)
    got = list(poses)
    assert fps == FPS and len(got) == 90
    np.testing.assert_allclose(got[-1][0], pos[-1], atol=1e-2)
    np.testing.assert_allclose(got[-1][1], rot[-1], atol=1e-4)


def test_gif_from_a_container_has_one_frame_per_stride(container, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "walk.gif"
    assert cli_preview.main(["preview", "--data", str(container), "--seconds", "0.5",
                             "--out", str(out), "--resolution", "96x64"]) == 0
    with Image.open(out) as gif:
        assert gif.size == (96, 64)
        assert gif.n_frames == 12                     # 60 model frames, stride 5 (<= 25 fps)
    assert "12 frame(s)" in capsys.readouterr().out


def test_mp4_and_png_from_a_container(container, tmp_path):
    import imageio_ffmpeg
    from PIL import Image

    mp4, png = tmp_path / "walk.mp4", tmp_path / "walk.png"
    common = ["--data", str(container), "--seconds", "0.5", "--resolution", "96x64"]
    assert cli_preview.main(["preview", *common, "--out", str(mp4)]) == 0
    reader = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    assert meta["size"] == (96, 64) and meta["fps"] == 60.0
    assert sum(1 for _ in reader) == 30
    assert cli_preview.main(["preview", *common, "--out", str(png)]) == 0
    image = np.asarray(Image.open(png))
    assert image.shape == (64, 96, 3)
    assert np.any(np.abs(image.astype(int) - image[0, 0].astype(int)) > 20)   # the bird is in view


def _small_bundle(directory, container_path):
    """Export a small random 2-layer CRBM normalised on the test walk (a real bundle)."""
    from model_export.export import export_model
    from model_export.params import CRBMModel, init_params

    frames = np.load(container_path)["frames"]
    rng = np.random.default_rng(3)
    layer1 = init_params(24, 16, 12, rng, scale=0.05)
    layer2 = init_params(16, 20, 12, rng, visible="binary", scale=0.1)
    model = CRBMModel(layer1, layer2, frames.mean(0), frames.std(0) + 1e-3,
                      np.zeros((24, 24)), {"init_scale": 0.01})
    export_model(model, directory, weights="float32")
    return directory


def test_preview_from_a_runtime_bundle(container, tmp_path):
    from PIL import Image

    bundle = _small_bundle(tmp_path / "bundle", container)
    out = tmp_path / "gen.gif"
    assert cli_preview.main(["preview", "--bundle", str(bundle), "--seconds", "0.25",
                             "--seed", "7", "--out", str(out), "--resolution", "64x48"]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 6                      # 30 model frames at 120 fps, stride 5
        frame = np.asarray(gif.convert("RGB"))
    assert np.any(np.abs(frame.astype(int) - frame[0, 0].astype(int)) > 20)   # a bird in view


@pytest.mark.parametrize("args, words", [
    (["--resolution", "big"], "WIDTHxHEIGHT"),
    (["--resolution", "95x64", "--out", "x.mp4"], "even width"),
    (["--out", "x.avi"], "unknown clip format"),
    (["--seconds", "0"], "positive"),
    ([], "no --out"),
])
def test_preview_errors(container, tmp_path, args, words):
    argv = ["preview", "--data", str(container)]
    if "--out" not in args and words != "no --out":
        argv += ["--out", str(tmp_path / "x.gif")]
    argv += [a if not a.startswith("x.") else str(tmp_path / a) for a in args]
    with pytest.raises(RenderError, match=words):
        cli_preview.main(argv)
