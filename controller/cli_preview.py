"""``vpigeon preview``: render a clip of the pigeon headless (MP4, GIF or PNG).

Usage::

    vpigeon preview --bundle B --seconds 5 --out walk.mp4 [--seed S] [--resolution WxH]
    vpigeon preview --data trial.npz --seconds 5 --out walk.gif [--sequence K]
    vpigeon preview --list-monitors
    vpigeon preview --window [--monitor M] [--fullscreen] [--seconds S] [--resolution WxH]

Poses come from the runtime model of bundle ``B`` (``RuntimeModel``, free
generation from the bundle's seed history with noise seed ``S``), integrated
to world poses from the origin by ``controller.kinematics.BodyIntegrator``;
or, with ``--data``, from a mocap container: its ``world_pos_mm`` /
``world_rot`` when present, else ``representation_to_world`` of sequence
``K``'s frames (missing dims are taken as stored). Without ``--bundle`` and
``--data`` the bundled default model (``controller/default_bundle``) is used.

The model steps at its own rate; every ``stride``-th frame is rendered so
that MP4 runs at ≤ 60 fps and GIF at ≤ 25 fps (``stride = ceil(fps / max)``);
a PNG is the clip's last frame. MP4 is written by the ffmpeg that the
``imageio-ffmpeg`` wheel ships (H.264, yuv420p, even sizes only).
A follow camera keeps the walking bird in view (``--fixed-camera``: the
rig's default camera instead).

``--window`` shows the bird live instead, in a desktop window of
``--resolution`` on monitor ``--monitor`` (``vpigeon display list``; ``--fullscreen``
for the monitor's own mode) through the rig's window target, one model frame
per model period, until Esc, closing the window, or ``--seconds``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator

import numpy as np

from controller.kinematics import BodyIntegrator, StartPose, representation_to_world
from vpigeon.cliutil import ArgumentParser, output_file
from vpigeon.errors import DataFormatError, RenderError

DEFAULT_BUNDLE = Path(__file__).parent / "default_bundle"

Poses = Iterator[tuple[np.ndarray, np.ndarray]]   # (pos_mm (4, 3), rot (4, 3, 3)) float32


def parse_resolution(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (W, H) pixels."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise RenderError(f"--resolution {text!r} is not WIDTHxHEIGHT",
                          hint="write it like 640x360") from None
    if width < 16 or height < 16:
        raise RenderError(f"--resolution {text} is too small", hint="use at least 16x16")
    return width, height


def model_poses(bundle_dir: Path, seed: int) -> tuple[float, Poses]:
    """(fps, endless pose iterator) of ``RuntimeModel`` generating from ``bundle_dir``."""
    from controller.runtime_model import RuntimeModel

    model = RuntimeModel.load(bundle_dir)
    model.reset(seed, None)

    def frames() -> Poses:
        frame = np.zeros(24, np.float32)
        pos, rot = np.zeros((4, 3)), np.zeros((4, 3, 3))
        body = BodyIntegrator(StartPose(np.zeros(2), 0.0))
        while True:
            model.step_generate(frame)
            body.step(frame, pos, rot)
            yield pos.astype(np.float32), rot.astype(np.float32)

    return float(model.fps), frames()


def _container_array(data, key: str, path: Path) -> np.ndarray:
    if key not in data:
        raise DataFormatError(f"{path}: key {key!r} missing from the mocap container")
    return np.asarray(data[key])


def container_poses(path: Path, sequence: int) -> tuple[float, Poses]:
    """(fps, pose iterator) of sequence ``sequence`` of a mocap container ``.npz``."""
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DataFormatError(f"{path}: not a readable .npz container ({exc})") from exc
    fps = float(_container_array(data, "fps", path))
    starts = _container_array(data, "sequence_starts", path).astype(int)
    frames = _container_array(data, "frames", path)
    if not 0 <= sequence < len(starts):
        raise DataFormatError(f"{path}: sequence {sequence} out of range (0..{len(starts) - 1})")
    stop = starts[sequence + 1] if sequence + 1 < len(starts) else len(frames)
    span = slice(starts[sequence], stop)
    if "world_pos_mm" in data and "world_rot" in data:
        pos, rot = np.asarray(data["world_pos_mm"])[span], np.asarray(data["world_rot"])[span]
    else:
        start = StartPose.from_array(_container_array(data, "start_poses", path)[sequence])
        pos, rot = representation_to_world(np.nan_to_num(frames[span]), start)
    pos, rot = pos.astype(np.float32), rot.astype(np.float32)
    return fps, iter(zip(pos, rot))


def _build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="vpigeon preview", description=__doc__.split("\n")[0])
    p.add_argument("--bundle", type=Path, help="runtime bundle directory (default: bundled model)")
    p.add_argument("--data", type=Path, help="mocap container .npz to play instead of a model")
    p.add_argument("--sequence", type=int, default=0, help="sequence of --data (default 0)")
    p.add_argument("--seconds", type=float, default=5.0, help="clip length in seconds (5)")
    p.add_argument("--out", type=Path, help="output .mp4, .gif or .png")
    p.add_argument("--seed", type=int, default=0, help="noise seed of the model (0)")
    p.add_argument("--resolution", default="640x360", help="WIDTHxHEIGHT (640x360)")
    p.add_argument("--samples", type=int, default=4, help="MSAA samples (4)")
    p.add_argument("--fixed-camera", action="store_true", help="use the default camera")
    p.add_argument("--list-monitors", action="store_true",
                   help="list the monitors a window target can use, and exit")
    p.add_argument("--window", action="store_true",
                   help="show the bird live in a window (Esc or closing it ends) instead of writing --out")
    p.add_argument("--monitor", default="0", help="with --window: monitor index or name (0)")
    p.add_argument("--fullscreen", action="store_true", help="with --window: fullscreen on the monitor")
    return p


def _list_monitors() -> int:
    from controller.render.monitors import format_table, list_monitors

    print("\n".join(format_table(list_monitors())))
    return 0


def show_live(poses: Poses, fps: float, size_px: tuple[int, int], monitor: str, fullscreen: bool,
              seconds: float | None, samples: int = 0, follow: bool = True) -> int:
    """Show ``poses`` (at ``fps``) in a window target until Esc/close or ``seconds``; frames shown."""
    import time

    from controller.render.camera import FollowCamera
    from controller.render.scene import RenderSettings
    from controller.render.window import WindowTarget

    target = WindowTarget(monitor, RenderSettings(samples=samples, photodiode_size_px=0),
                          fullscreen=fullscreen, size_px=None if fullscreen else size_px,
                          mode_mismatch="warn")
    camera = FollowCamera(target.size_px, fps) if follow else None
    period_ns, start = int(1e9 / fps), time.monotonic_ns()
    end = None if seconds is None else start + int(seconds * 1e9)
    shown = 0
    try:
        for k, pose in enumerate(poses):
            _finite_or_raise(k, *pose)
            due = start + k * period_ns
            if target.should_close or (end is not None and due >= end):
                break
            if camera is not None:
                target.set_camera(*camera.update(pose[0][0]))
            target.draw(*pose, False)
            time.sleep(max(0.0, (due - time.monotonic_ns()) / 1e9))
            target.present()
            shown += 1
    finally:
        target.close()
    return shown


def _pose_source(args) -> tuple[float, Poses, str]:
    if args.data is not None:
        fps, poses = container_poses(args.data, args.sequence)
        return fps, poses, str(args.data)
    bundle = args.bundle or DEFAULT_BUNDLE
    fps, poses = model_poses(bundle, args.seed)
    return fps, poses, f"{bundle} seed {args.seed}"


def _finite_or_raise(k: int, pos: np.ndarray, rot: np.ndarray) -> None:
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rot))):
        raise RenderError(f"frame {k}: the pose is not finite (NaN or inf)",
                          hint="check the bundle or data file; retrain or re-export")


def render_clip(poses: Poses, fps: float, out: Path, size_px: tuple[int, int],
                seconds: float, samples: int = 4, follow: bool = True) -> int:
    """Render ``seconds`` of ``poses`` (at ``fps``) to ``out``; return frames written.

    A ``.png`` gets the clip's last frame only.
    """
    from controller.render.camera import FollowCamera
    from controller.render.headless import HeadlessTarget
    from controller.render.scene import RenderSettings
    from controller.render.video import MAX_FPS, ClipWriter, clip_format

    still = clip_format(out) == ".png"
    stride = max(1, math.ceil(fps / MAX_FPS[clip_format(out)]))
    camera = FollowCamera(size_px, fps) if follow else None
    total = max(1, int(round(seconds * fps)))
    pose = None
    with HeadlessTarget(size_px, RenderSettings(samples=samples, photodiode_size_px=0)) as target, \
            ClipWriter(out, size_px, fps / stride) as writer:
        for k, pose in zip(range(total), poses):
            _finite_or_raise(k, *pose)
            if camera is not None:
                view, proj = camera.update(pose[0][0])
            if still or k % stride:
                continue
            if camera is not None:
                target.set_camera(view, proj)
            target.draw(*pose, False)
            writer.add(target.read_pixels())
        if still and pose is not None:
            if camera is not None:
                target.set_camera(view, proj)
            target.draw(*pose, False)
            writer.add(target.read_pixels())
        return writer.frames_written


def main(argv: list[str]) -> int:
    """``vpigeon preview ...``; ``argv[0]`` is the command name."""
    args = _build_parser().parse_args(argv[1:])
    if args.list_monitors:
        return _list_monitors()
    if args.window:
        if args.seconds <= 0:
            raise RenderError(f"--seconds {args.seconds} must be positive", hint="e.g. --seconds 5")
        fps, poses, source = _pose_source(args)
        seconds = args.seconds if "--seconds" in argv else None  # --window: until Esc unless given
        print(f"showing {source} at {fps:g} fps in a window (Esc or close it to end)", flush=True)
        count = show_live(poses, fps, parse_resolution(args.resolution), args.monitor, args.fullscreen,
                          seconds, samples=0, follow=not args.fixed_camera)
        print(f"showed {count} frame(s)")
        return 0
    if args.out is None:
        raise RenderError("no --out file given", hint="pass --out walk.mp4 (or .gif, .png)")
    if args.seconds <= 0:
        raise RenderError(f"--seconds {args.seconds} must be positive", hint="e.g. --seconds 5")
    size = parse_resolution(args.resolution)
    from controller.render.video import clip_format
    clip_format(args.out)  # an unknown extension fails before the folder is made
    output_file(args.out, what="preview")
    fps, poses, source = _pose_source(args)
    count = render_clip(poses, fps, args.out, size, args.seconds, args.samples,
                        follow=not args.fixed_camera)
    print(f"wrote {args.out}: {count} frame(s) at {size[0]}x{size[1]} from {source}")
    return 0
