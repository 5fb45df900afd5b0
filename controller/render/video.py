"""Clip writers for previews: MP4 (H.264 through imageio-ffmpeg), GIF and PNG (Pillow).

MP4 uses the ffmpeg binary that the ``imageio-ffmpeg`` wheel ships (no system
ffmpeg needed), libx264, yuv420p, CRF 20; width and height must be even.
GIF stores frame delays in 1/100 s, so its playback rate is the requested
rate rounded to that. PNG keeps only the last frame (a still for reports).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vpigeon.errors import RenderError

FORMATS = (".mp4", ".gif", ".png")
MAX_FPS = {".mp4": 60.0, ".gif": 25.0, ".png": 1e9}


def clip_format(path: str | Path) -> str:
    """The output format (``.mp4``, ``.gif``, ``.png``) from ``path``'s suffix, or RenderError."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise RenderError(f"cannot write {path}: unknown clip format {suffix or '(none)'!r}",
                          hint="name the output .mp4, .gif or .png")
    return suffix


class ClipWriter:
    """Collects (H, W, 3) uint8 frames and writes them to ``path`` at ``fps``.

    Use as a context manager; the file is complete after :meth:`close`.
    """

    def __init__(self, path: str | Path, size_px: tuple[int, int], fps: float):
        self.path = Path(path)
        self.format = clip_format(path)
        self.size_px = size_px
        self.fps = float(fps)
        self.frames_written = 0
        self._frames: list[np.ndarray] = []
        self._ffmpeg = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.format == ".mp4":
            self._open_ffmpeg()

    def _open_ffmpeg(self) -> None:
        width, height = self.size_px
        if width % 2 or height % 2:
            raise RenderError(f"MP4 needs an even width and height, got {width}x{height}",
                              hint="pass an even --resolution such as 640x360")
        import imageio_ffmpeg

        self._ffmpeg = imageio_ffmpeg.write_frames(
            str(self.path), (width, height), fps=self.fps, codec="libx264", pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
            output_params=["-crf", "20"])
        self._ffmpeg.send(None)

    def add(self, frame: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 frame."""
        if self._ffmpeg is not None:
            self._ffmpeg.send(np.ascontiguousarray(frame))
        elif self.format == ".gif":
            self._frames.append(frame)
        else:
            self._frames[:] = [frame]
        self.frames_written += 1

    def close(self) -> None:
        """Finish the file."""
        if self._ffmpeg is not None:
            self._ffmpeg.close()
            self._ffmpeg = None
            return
        if not self._frames:
            return
        from PIL import Image

        images = [Image.fromarray(f, "RGB") for f in self._frames]
        if self.format == ".gif":
            images[0].save(self.path, save_all=True, append_images=images[1:],
                           duration=round(1000.0 / self.fps), loop=0)
        else:
            images[-1].save(self.path)
        self._frames = []

    def __enter__(self) -> "ClipWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
