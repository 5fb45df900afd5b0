"""Rendering of the procedural pigeon (moderngl).

- :class:`~controller.render.headless.HeadlessTarget`: EGL, offscreen;
- :class:`~controller.render.window.WindowTarget`: glfw fullscreen, vsync;
- :func:`~controller.render.window.list_monitors`;
- :mod:`~controller.render.camera`: matrices (column-vector convention);
- :mod:`~controller.render.poses`: reference poses.

Both targets implement ``controller.interfaces.RenderTarget``. Submodules are
imported on use so that importing this package opens no GL context.
"""
