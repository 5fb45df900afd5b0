"""The rig part of ``make demo``: the daemon headless on ``sim://`` with the bundled model.

:func:`run_demo` writes a rig config into ``out_dir``, runs the daemon for
``seconds`` at 120 Hz (headless EGL target, simulated sync device with a
simulated display/photodiode, SCHED_FIFO where permitted), prints the session summary (frames, drops,
lateness percentiles, time per stage, sync) and renders a preview image of
the bird's last logged pose. ``python -m controller.rig_demo [OUT_DIR]``
runs it on its own.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from controller import config
from controller.cli_session import format_summary
from controller.daemon import Daemon
from controller.session_read import read_frames, summarize


def demo_config(out_dir: Path, bundle: Path | None = None, size_px=(256, 192), fifo_priority: int = 0) -> Path:
    """Write the demo's rig TOML into ``out_dir`` and return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "demo-rig.toml"
    path.write_text(f"""# written by controller.rig_demo (see docs/example-rig.toml for every key)
[display]
refresh_hz = 120.0
width_px = {size_px[0]}
height_px = {size_px[1]}
target = "headless"
[render]
samples = 0
[model]
bundle = "{bundle or ''}"
[sync]
url = "sim://?display_latency_us=4000&display_jitter_us=200&seed=1"
display_latency_ms = 4.0
[session]
log_dir = "sessions"
mode = "generate"
seed = 7
[control]
socket = "ctl.sock"
[realtime]
fifo_priority = {int(fifo_priority)}
""")
    return path


def render_preview(session: Path, out_png: Path, size_px=(640, 480)) -> Path:
    """Render the last logged world pose of ``session`` to a PNG (headless)."""
    from PIL import Image

    from controller.render.camera import orbit_camera
    from controller.render.headless import HeadlessTarget
    rows = read_frames(session)
    pos = rows["world_pos_mm"][-1].astype(np.float32)
    rot = rows["world_rot"][-1].astype(np.float32)
    target = HeadlessTarget(size_px)
    try:
        look_at_mm = (float(pos[0, 0]), float(pos[0, 1]), float(np.clip(pos[0, 2], 50.0, 300.0)))
        heading_deg = float(np.degrees(np.arctan2(rot[0, 1, 0], rot[0, 0, 0])))
        view, proj = orbit_camera(look_at_mm, 650.0, heading_deg - 70.0, 12.0, size_px)  # left flank
        target.set_camera(np.asarray(view, np.float32), np.asarray(proj, np.float32))
        target.draw(pos, rot, False)
        target.present()
        Image.fromarray(target.read_pixels()).save(out_png)
    finally:
        target.close()
    return out_png


def run_demo(out_dir: str | Path = "demo-out", seconds: float = 20.0, bundle: Path | None = None,
             fifo_priority: int = 50) -> dict:
    """Run the daemon for ``seconds``, print the summary, write ``preview.png``; returns the summary.

    ``fifo_priority`` > 0 (default 50, as installed) runs the real-time layout where permitted (else
    a warning and ordinary scheduling); 0 leaves the scheduler alone.
    """
    out_dir = Path(out_dir).resolve()
    cfg = config.load(demo_config(out_dir, bundle, fifo_priority=fifo_priority))
    before = set(cfg.session.log_dir.glob("*.sqlite")) if cfg.session.log_dir.exists() else set()
    print(f"rig demo: {seconds:g} s at {cfg.display.refresh_hz:g} Hz, headless "
          f"{cfg.display.width_px}x{cfg.display.height_px}, {cfg.sync.url}, bundle {cfg.model.bundle}")
    Daemon(cfg, seconds=seconds, environ={}).run()
    session = sorted(set(cfg.session.log_dir.glob("*.sqlite")) - before)[-1]
    summary = summarize(session)
    print(format_summary(summary))
    png = render_preview(session, out_dir / "preview.png")
    print(f"preview image: {png}")
    summary["preview"] = str(png)
    return summary


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    run_demo(args[0] if args else "demo-out", float(args[1]) if len(args) > 1 else 20.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
