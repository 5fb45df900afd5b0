"""Headless OpenGL drawing of calibration patterns (test grid, luminance wedge).

The rig's ``RenderTarget`` draws only the pigeon, so calibration patterns are
drawn here, offscreen, with a small moderngl EGL context. The drawing uses the
same two things the rig uses: the camera ``(view, proj)`` from
:mod:`calibration.geometry` (so a ruler on the glass checks the very matrices
the rig gets) and a gamma LUT applied in the fragment shader (so the wedge
checks the very LUT the rig gets).

Shapes are flat quads given by their four world corners (mm); each has a
requested *relative luminance* in [0, 1] (0 = the display's black, 1 = its
white). The fragment shader maps it through the LUT to a drive level.
"""

from __future__ import annotations

import moderngl
import numpy as np

from vpigeon.errors import RenderError

__all__ = ["PatternRenderer", "identity_lut", "lut_lookup"]

_VERTEX_SHADER = """
#version 330
uniform mat4 u_view;
uniform mat4 u_proj;
in vec3 in_pos_mm;
in float in_level;
out float v_level;
void main() {
    v_level = in_level;
    gl_Position = u_proj * u_view * vec4(in_pos_mm, 1.0);
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform sampler2D u_lut;
uniform int u_lut_size;
in float v_level;
out vec4 f_color;
void main() {
    // linear interpolation between entries i and i + 1, as np.interp on a 0..1 grid
    float x = clamp(v_level, 0.0, 1.0) * float(u_lut_size - 1);
    int i = min(int(floor(x)), u_lut_size - 2);
    float lo = texelFetch(u_lut, ivec2(i, 0), 0).r;
    float hi = texelFetch(u_lut, ivec2(i + 1, 0), 0).r;
    f_color = vec4(vec3(mix(lo, hi, x - float(i))), 1.0);
}
"""


def identity_lut(size: int = 256) -> np.ndarray:
    """A LUT that changes nothing, (size,) float32 ramp 0..1."""
    return np.linspace(0.0, 1.0, size, dtype=np.float32)


def lut_lookup(lut: np.ndarray, level: np.ndarray) -> np.ndarray:
    """What the shader computes: linear interpolation of ``lut`` (L,) at ``level`` (...,) in [0, 1]."""
    lut = np.asarray(lut, dtype=float)
    grid = np.linspace(0.0, 1.0, lut.size)
    return np.interp(np.clip(level, 0.0, 1.0), grid, lut)


class PatternRenderer:
    """Offscreen framebuffer that draws world-space quads through a gamma LUT.

    Parameters
    ----------
    size_px : (2,) width, height of the framebuffer (px).
    """

    def __init__(self, size_px: tuple[int, int]):
        self.size_px = (int(size_px[0]), int(size_px[1]))
        try:
            self._ctx = moderngl.create_standalone_context(require=330, backend="egl")
        except Exception as exc:  # moderngl raises plain Exception for a missing EGL
            raise RenderError(f"calibration pattern: cannot create a headless EGL context ({exc})") from None
        self._prog = self._ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self._fbo = self._ctx.simple_framebuffer(self.size_px, components=4)
        self._lut_tex = None
        self.set_gamma_lut(identity_lut())

    def set_gamma_lut(self, lut: np.ndarray) -> None:
        """``lut``: (L,) float in [0, 1], L ≥ 2; applied to every drawn level."""
        lut = np.ascontiguousarray(lut, dtype=np.float32).ravel()
        if lut.size < 2 or not np.all(np.isfinite(lut)):
            raise RenderError(f"calibration pattern: gamma LUT needs ≥ 2 finite entries, got {lut.size}")
        if self._lut_tex is not None:
            self._lut_tex.release()
        self._lut_tex = self._ctx.texture((lut.size, 1), 1, np.clip(lut, 0, 1).tobytes(), dtype="f4")
        self._lut_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._lut_size = int(lut.size)

    def render(self, quads_mm: np.ndarray, levels: np.ndarray, view: np.ndarray, proj: np.ndarray,
               background_level: float = 0.0) -> np.ndarray:
        """Draw quads and read the frame back.

        Parameters
        ----------
        quads_mm : (Q, 4, 3) array
            Corners of each quad in world mm, in order around the quad.
        levels : (Q,) array
            Requested relative luminance of each quad, in [0, 1].
        view, proj : (4, 4) arrays, column-vector convention.
        background_level : float
            Relative luminance of everything else.

        Returns
        -------
        (H, W, 3) uint8, row 0 at the top of the screen.
        """
        vertices = self._vertices(np.asarray(quads_mm, dtype=np.float32), np.asarray(levels, dtype=np.float32))
        bg = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]], np.float32)
        self._fbo.use()
        self._fbo.clear(0.0, 0.0, 0.0, 1.0)
        self._prog["u_lut_size"].value = self._lut_size
        self._lut_tex.use(0)
        self._prog["u_lut"].value = 0
        eye4 = np.eye(4, dtype=np.float32)
        clip_bg = (bg * 2.0 - 1.0) * np.array([1, 1, 0], np.float32)  # full-screen quad in clip space
        self._draw(self._vertices(clip_bg, np.array([background_level], np.float32)), eye4, eye4)
        if len(vertices):
            self._draw(vertices, view, proj)
        raw = self._fbo.read(components=3, alignment=1)
        width, height = self.size_px
        return np.frombuffer(raw, dtype=np.uint8).reshape(height, width, 3)[::-1].copy()

    @staticmethod
    def _vertices(quads: np.ndarray, levels: np.ndarray) -> np.ndarray:
        """(Q, 4, 3) quads + (Q,) levels -> (Q * 6, 4) float32 triangle vertices."""
        tri = quads[:, [0, 1, 2, 0, 2, 3], :]
        lev = np.broadcast_to(levels[:, None, None], tri.shape[:2] + (1,))
        return np.ascontiguousarray(np.concatenate([tri, lev], axis=-1).reshape(-1, 4), dtype=np.float32)

    def _draw(self, vertices: np.ndarray, view: np.ndarray, proj: np.ndarray) -> None:
        self._prog["u_view"].write(np.ascontiguousarray(np.asarray(view, np.float32).T).tobytes())
        self._prog["u_proj"].write(np.ascontiguousarray(np.asarray(proj, np.float32).T).tobytes())
        vbo = self._ctx.buffer(vertices.tobytes())
        vao = self._ctx.vertex_array(self._prog, [(vbo, "3f 1f", "in_pos_mm", "in_level")])
        vao.render()
        vao.release()
        vbo.release()

    def close(self) -> None:
        """Release the GL objects and the context."""
        if self._ctx is not None:
            self._ctx.release()
            self._ctx = None

    def __enter__(self) -> "PatternRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
