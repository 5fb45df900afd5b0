"""The GL side of the pigeon: program, buffers, camera, gamma LUT, photodiode patch.

:class:`PigeonScene` is shared by the headless and the window targets; it
draws into whatever framebuffer it is given. Everything is allocated in the
constructor. Per frame :meth:`PigeonScene.draw` only recomputes the bone
matrices into a fixed float32 array (:class:`~controller.render.skeleton.
PigeonSkeleton`), writes it into the uniform buffer, and issues one draw call.

Partial redraw (``RenderSettings.dirty_rect``, on by default): the
framebuffer is kept between frames and each frame clears and draws only
inside the scissor box of the bird's screen rectangle now and in the last
frame (:mod:`~controller.render.dirty_rect`), plus the photodiode patch. The
whole framebuffer is redrawn on the first frame, after a camera, gamma LUT or
background change, after :meth:`PigeonScene.invalidate`, and when the scene
draws into another framebuffer. The picture is the full redraw's, pixel for
pixel (tests/test_render_dirty_rect.py).

Gamma: the fragment shader maps the final colour through the LUT; the
background colour is mapped by the same LUT on the CPU when either changes;
the **photodiode patch is drawn at full white (1, 1, 1) or black (0, 0, 0)
and is not gamma-mapped** (the photodiode needs the display's full swing, and
0 and 1 are the LUT's fixed points on any monotone display anyway).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import moderngl
import numpy as np

from controller.render.camera import camera_position_mm, default_camera
from controller.render.dirty_rect import BirdScreenBounds, DirtyRect, bone_box_corners
from controller.render.pigeon_model import (
    BONE_COUNT, PigeonColours, PigeonDimensions, build_pigeon_mesh,
)
from controller.render.shaders import FRAGMENT_SHADER, LUT_CAPACITY, VERTEX_SHADER
from controller.render.skeleton import PigeonSkeleton
from vpigeon.errors import RenderError

CORNERS = ("top-left", "top-right", "bottom-left", "bottom-right")


@dataclass(frozen=True)
class RenderSettings:
    """Appearance and photodiode-patch settings of a render target.

    Attributes
    ----------
    background_rgb : tuple of 3 float
        Background colour in [0, 1] before the gamma LUT.
    photodiode_corner : str
        One of ``CORNERS``.
    photodiode_size_px : int
        Side of the square patch in pixels (0 disables it).
    samples : int
        MSAA samples (0 = off; on llvmpipe 4 samples cost several times the frame).
    dirty_rect : bool
        Redraw only where the bird is and was (see the module docstring);
        False redraws the whole framebuffer every frame.
    light_dir : tuple of 3 float
        World direction towards the key light (normalised on use).
    """

    background_rgb: tuple = (0.55, 0.60, 0.52)
    photodiode_corner: str = "bottom-right"
    photodiode_size_px: int = 64
    samples: int = 0
    dirty_rect: bool = True
    light_dir: tuple = (0.35, -0.55, 0.75)
    colours: PigeonColours = field(default_factory=PigeonColours)
    dims: PigeonDimensions = field(default_factory=PigeonDimensions)


def patch_viewport(size_px: tuple[int, int], corner: str, side_px: int) -> tuple[int, int, int, int]:
    """GL viewport (x, y, w, h), origin bottom-left, of the photodiode patch."""
    if corner not in CORNERS:
        raise RenderError(f"photodiode corner {corner!r} is not one of {', '.join(CORNERS)}",
                          hint="set render.photodiode_corner to a listed corner")
    w, h = size_px
    side = max(0, min(int(side_px), w, h))
    x = 0 if corner.endswith("left") else w - side
    y = 0 if corner.startswith("bottom") else h - side
    return (x, y, side, side)


def identity_lut(size: int = 256) -> np.ndarray:
    """(size,) float32 identity LUT."""
    return np.linspace(0.0, 1.0, size, dtype=np.float32)


def lut_as_rgb(lut: np.ndarray) -> np.ndarray:
    """Validate a LUT, (L,) or (L, 3) float in [0, 1]; return (L, 3) float32."""
    table = np.asarray(lut, dtype=np.float32)
    if table.ndim == 1:
        table = np.repeat(table[:, None], 3, axis=1)
    if table.ndim != 2 or table.shape[1] != 3 or table.shape[0] < 2:
        raise RenderError(f"gamma LUT has shape {np.shape(lut)}; expected (L,) or (L, 3) with L >= 2",
                          hint="pass the inverse LUT from `vpigeon calibrate gamma`")
    if not np.all(np.isfinite(table)) or table.min() < 0.0 or table.max() > 1.0:
        raise RenderError("gamma LUT values must be finite and within [0, 1]",
                          hint="re-run `vpigeon calibrate gamma`; its LUT is normalised to [0, 1]")
    return np.ascontiguousarray(table)


def map_through_lut(rgb, table: np.ndarray) -> np.ndarray:
    """Map colour ``rgb`` (3,) through ``table`` (L, 3) as the shader does."""
    grid = np.linspace(0.0, 1.0, len(table))
    c = np.clip(np.asarray(rgb, float), 0.0, 1.0)
    return np.array([np.interp(c[k], grid, table[:, k]) for k in range(3)])


def make_framebuffer(ctx: moderngl.Context, size_px: tuple[int, int],
                     samples: int) -> moderngl.Framebuffer:
    """An RGBA8 colour + depth framebuffer (multisampled when ``samples`` > 0)."""
    colour = ctx.renderbuffer(size_px, 4, samples=samples)
    depth = ctx.depth_renderbuffer(size_px, samples=samples)
    return ctx.framebuffer(color_attachments=[colour], depth_attachment=depth)


def read_rgb(fbo: moderngl.Framebuffer, size_px: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 copy of a single-sample framebuffer, top row first."""
    data = fbo.read(components=3, alignment=1)
    width, height = size_px
    return np.frombuffer(data, np.uint8).reshape(height, width, 3)[::-1].copy()


class PigeonScene:
    """GL resources of the pigeon on one context, drawn into a given framebuffer.

    Parameters
    ----------
    ctx : moderngl.Context
    size_px : (int, int)
        Framebuffer (width, height) in pixels.
    settings : RenderSettings, optional
    """

    def __init__(self, ctx: moderngl.Context, size_px: tuple[int, int],
                 settings: RenderSettings | None = None):
        self.ctx = ctx
        self.size_px = (int(size_px[0]), int(size_px[1]))
        self.settings = settings or RenderSettings()
        self.skeleton = PigeonSkeleton(self.settings.dims)
        self.program = ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=FRAGMENT_SHADER)
        self._build_buffers()
        self._view_cm = np.zeros((4, 4), np.float32)   # column-major copies for upload
        self._proj_cm = np.zeros((4, 4), np.float32)
        self._patch = patch_viewport(self.size_px, self.settings.photodiode_corner,
                                     self.settings.photodiode_size_px)
        light = np.asarray(self.settings.light_dir, float)
        self.program["u_light_dir"].value = tuple(light / np.linalg.norm(light))
        self.program["u_iridescent"].value = tuple(self.settings.colours.neck_sheen)
        self._lut_table = identity_lut()
        self._lut_block = np.zeros((LUT_CAPACITY, 4), np.float32)
        self._lut_ubo = ctx.buffer(reserve=self._lut_block.nbytes)
        self.program["Lut"].binding = 1
        self.set_gamma_lut(self._lut_table)
        self.set_camera(*default_camera(self.size_px))

    def _build_buffers(self) -> None:
        mesh = build_pigeon_mesh(self.settings.dims, self.settings.colours)
        self.vertex_count = len(mesh.positions_mm)
        self.triangle_count = len(mesh.triangles)
        self._vbo = self.ctx.buffer(mesh.interleaved().tobytes())
        self._ibo = self.ctx.buffer(mesh.triangles.astype(np.int32).tobytes())
        self._ubo = self.ctx.buffer(reserve=self.skeleton.bones.nbytes)
        bounds = BirdScreenBounds(bone_box_corners(mesh.positions_mm, mesh.bone, BONE_COUNT),
                                  self.size_px)
        self._bounds = bounds
        self._dirty_by_fbo: dict[int, DirtyRect] = {}  # one per framebuffer drawn into (render ring)
        self._dirty = self._dirty_for(None)
        self.program["Bones"].binding = 0
        self.vao = self.ctx.vertex_array(
            self.program,
            [(self._vbo, "3f 3f 3f 1f 1f", "in_pos", "in_normal", "in_color", "in_material",
              "in_bone")],
            index_buffer=self._ibo, index_element_size=4)

    def set_camera(self, view: np.ndarray, proj: np.ndarray) -> None:
        """Set ``view`` and ``proj``, (4, 4) each, column-vector convention (camera.py)."""
        view = np.asarray(view)
        proj = np.asarray(proj)
        if view.shape != (4, 4) or proj.shape != (4, 4):
            raise RenderError(f"camera matrices have shapes {view.shape} and {proj.shape}; "
                              "expected (4, 4) each", hint="pass 4x4 float32 view and proj")
        np.copyto(self._view_cm, view.T)
        np.copyto(self._proj_cm, proj.T)
        self.program["u_view"].write(self._view_cm)
        self.program["u_proj"].write(self._proj_cm)
        self.program["u_cam_pos"].value = tuple(float(v) for v in camera_position_mm(view))
        self._bounds.set_camera(view, proj)
        self.invalidate()

    def set_gamma_lut(self, lut: np.ndarray) -> None:
        """Upload ``lut`` (L,) (or (L, 3) per channel) float32 in [0, 1].

        LUTs longer than ``LUT_CAPACITY`` are resampled to it (linear).
        """
        table = lut_as_rgb(lut)
        if len(table) > LUT_CAPACITY:
            grid = np.linspace(0.0, 1.0, LUT_CAPACITY)
            source = np.linspace(0.0, 1.0, len(table))
            table = np.column_stack([np.interp(grid, source, table[:, k]) for k in range(3)])
            table = table.astype(np.float32)
        self._lut_block[:] = 0.0
        self._lut_block[:len(table), :3] = table
        self._lut_ubo.write(self._lut_block)
        self._lut_table = table
        identity = np.allclose(table, np.linspace(0.0, 1.0, len(table))[:, None], atol=1e-7)
        self.program["u_lut_size"].value = len(table)
        self.program["u_lut_identity"].value = bool(identity)
        self.set_background(self.settings.background_rgb)

    def set_background(self, rgb) -> None:
        """Background colour ``rgb`` (3,) in [0, 1], before the gamma LUT."""
        self.background_rgb = tuple(float(v) for v in rgb)
        self._clear_rgb = tuple(float(v) for v in map_through_lut(rgb, self._lut_table))
        self.invalidate()

    def invalidate(self) -> None:
        """Redraw whole framebuffers next frame (call after drawing anything else into one)."""
        for dirty in self._dirty_by_fbo.values():
            dirty.invalidate()

    def _dirty_for(self, fbo) -> DirtyRect:
        """The partial-redraw state of ``fbo`` (each framebuffer of a render ring keeps its own)."""
        key = None if fbo is None else fbo.glo
        dirty = self._dirty_by_fbo.get(key)
        if dirty is None:
            dirty = self._dirty_by_fbo[key] = DirtyRect(self._bounds, self.size_px)
        return dirty

    @property
    def last_redraw_px(self) -> tuple[int, int, int, int] | None:
        """(x, y, w, h), origin bottom-left, that the last frame redrew; None = everything."""
        return self._dirty.last_scissor

    def draw(self, fbo: moderngl.Framebuffer, pos_mm: np.ndarray, rot: np.ndarray,
             photodiode_on: bool | None) -> None:
        """Draw the bird at segment poses ``pos_mm`` (4, 3), ``rot`` (4, 3, 3) into ``fbo``.

        ``photodiode_on`` None leaves the patch out (the render ring draws it at present).
        """
        if pos_mm.shape != (4, 3) or rot.shape != (4, 3, 3):
            raise RenderError(f"pose arrays have shapes {pos_mm.shape} and {rot.shape}; "
                              "expected (4, 3) and (4, 3, 3)",
                              hint="pass world segment poses in the order body, head, left_foot, right_foot")
        bones = self.skeleton.update(pos_mm, rot)
        self._ubo.write(bones)
        fbo.use()
        self._dirty = self._dirty_for(fbo)
        fbo.scissor = self._dirty.for_bird(fbo, bones) if self.settings.dirty_rect else None
        r, g, b = self._clear_rgb
        fbo.clear(r, g, b, 1.0, depth=1.0)
        self.ctx.enable_only(moderngl.DEPTH_TEST | moderngl.CULL_FACE)   # CCW = front (mesh.py)
        self._ubo.bind_to_uniform_block(0)
        self._lut_ubo.bind_to_uniform_block(1)
        self.vao.render(moderngl.TRIANGLES)
        fbo.scissor = None
        self.draw_patch(fbo, photodiode_on)

    def draw_blank(self, fbo: moderngl.Framebuffer, photodiode_on: bool | None) -> None:
        """Background and photodiode patch only (``photodiode_on`` None: no patch)."""
        fbo.use()
        self._dirty = self._dirty_for(fbo)
        fbo.scissor = self._dirty.for_blank(fbo) if self.settings.dirty_rect else None
        r, g, b = self._clear_rgb
        fbo.clear(r, g, b, 1.0, depth=1.0)
        fbo.scissor = None
        self.draw_patch(fbo, photodiode_on)

    def draw_patch(self, fbo: moderngl.Framebuffer, photodiode_on: bool | None) -> None:
        """The photodiode patch, full white (on) or black (off), not gamma-mapped; None: nothing."""
        if self._patch[2] == 0 or photodiode_on is None:
            return
        level = 1.0 if photodiode_on else 0.0
        fbo.clear(level, level, level, 1.0, viewport=self._patch)

    def release(self) -> None:
        """Free the GL objects (the context stays)."""
        for obj in (self.vao, self._vbo, self._ibo, self._ubo, self._lut_ubo, self.program):
            obj.release()


class SceneTarget:
    """The drawing half of a ``RenderTarget``, shared by the headless and window targets.

    Subclasses set ``self.ctx``, ``self.size_px``, ``self.scene`` (a :class:`PigeonScene`),
    ``self.samples``, ``self._fbo`` (the framebuffer drawn into) and ``self._resolved``
    (``_fbo`` itself, or its single-sample copy under MSAA) and implement ``present``,
    ``present_slot`` and ``close``.

    Two ways to draw: the serial path (:meth:`draw` / :meth:`draw_blank`, then the
    subclass's ``present``) and the render-ahead ring (:meth:`start_ring`,
    :meth:`render_slot`, :meth:`slot_ready`, then ``present_slot``;
    :mod:`controller.render.render_ring`).
    """

    ctx: "moderngl.Context"
    size_px: tuple[int, int]
    scene: PigeonScene
    samples: int
    _fbo: "moderngl.Framebuffer"
    _resolved: "moderngl.Framebuffer"
    ring = None  # RenderRing once start_ring() was called
    _shown = None  # the framebuffer of the last frame drawn or presented

    def read_pixels(self) -> np.ndarray:
        """The last drawn frame as (H, W, 3) uint8, top row first (allocates; on request only)."""
        shown = self._shown or self._fbo
        if self.samples > 0:
            self.ctx.copy_framebuffer(self._resolved, shown)
            shown = self._resolved
        return read_rgb(shown, self.size_px)

    def set_camera(self, view: np.ndarray, proj: np.ndarray) -> None:
        """``view``, ``proj``: (4, 4) float32, column-vector convention."""
        self.scene.set_camera(view, proj)

    def set_gamma_lut(self, lut: np.ndarray) -> None:
        """``lut``: (L,) (or (L, 3)) float32 in [0, 1], applied in the fragment shader."""
        self.scene.set_gamma_lut(lut)

    def draw(self, pos_mm: np.ndarray, rot: np.ndarray, photodiode_on: bool) -> None:
        """Draw the bird at world segment poses ``pos_mm`` (4, 3), ``rot`` (4, 3, 3)."""
        self.scene.draw(self._fbo, pos_mm, rot, photodiode_on)
        self._shown = self._fbo

    def draw_blank(self, photodiode_on: bool) -> None:
        """Background and photodiode patch only."""
        self.scene.draw_blank(self._fbo, photodiode_on)
        self._shown = self._fbo

    # -- render ahead ----------------------------------------------------------
    def start_ring(self, n: int) -> None:
        """Allocate the render-ahead ring: ``n`` framebuffers (slot j goes into j % n)."""
        from controller.render.render_ring import RenderRing
        if self.ring is not None:
            self.ring.release()
        self.ring = RenderRing(self.ctx, self.scene, self.size_px, n,
                               lambda: make_framebuffer(self.ctx, self.size_px, self.samples))

    def render_slot(self, slot: int, pos_mm: np.ndarray, rot: np.ndarray, blank: bool) -> None:
        """Submit slot ``slot``'s frame into its ring framebuffer (no patch; returns at once)."""
        self.ring.render(slot, pos_mm, rot, blank)

    def slot_ready(self, slot: int, timeout_ns: int = 0) -> bool:
        """True when slot ``slot``'s frame is complete (a fence poll; waits up to ``timeout_ns``)."""
        return self.ring.ready(slot, timeout_ns)

    def _finish_slot(self, slot: int, patch_on: bool) -> "moderngl.Framebuffer":
        fbo = self.ring.finish(slot, patch_on)
        self._shown = fbo
        return fbo

    def _release_ring(self) -> None:
        if self.ring is not None:
            self.ring.release()
            self.ring = None
