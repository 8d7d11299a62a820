"""The 360° viewer's GPU path: a PanoView's perspective frames drawn by a fragment shader.

Each pixel's ray is traced on the GPU (the same pinhole and equirectangular conventions as
geometry.perspective: longitude wraps, latitude clamps) and the mip level PanoView would
sample is read bilinearly from a texture; the overlays (depth, stretch, grid) are blended
in the same pass. A new yaw, pitch or field of view then costs one draw, so a drag keeps
up at any size. PanoView keeps everything else (hotspots, compass, the flat view, walks),
painted over the frame with QPainter.

GpuSurface is a child QOpenGLWidget that fills its PanoView and lets its mouse events
through. It is made where `chosen()`: an OpenGL 3.3 context on a hardware renderer (not
on Qt's offscreen platform), UNROLL_VIEWER=gpu|cpu to force either; a shader that does not
build, or a level the GPU cannot hold, hands the view back to the CPU.
"""

from __future__ import annotations

import logging
import math
import os
import time
from functools import lru_cache

import numpy as np
from PySide6.QtCore import QCoreApplication, Qt
from PySide6.QtGui import QGuiApplication, QOffscreenSurface, QOpenGLContext, QPainter, QSurfaceFormat
from PySide6.QtOpenGL import (QOpenGLPaintDevice, QOpenGLShader, QOpenGLShaderProgram,
                              QOpenGLVertexArrayObject)
from PySide6.QtOpenGLWidgets import QOpenGLWidget

log = logging.getLogger(__name__)

GL_MAX_TEXTURE_SIZE, GL_RENDERER = 0x0D33, 0x1F01
GL_TRIANGLES = 0x0004
GL_TEXTURE_2D, GL_TEXTURE0 = 0x0DE1, 0x84C0
GL_RGBA8, GL_BGRA, GL_UNSIGNED_BYTE, GL_UNPACK_ALIGNMENT = 0x8058, 0x80E1, 0x1401, 0x0CF5
GL_TEXTURE_MIN_FILTER, GL_TEXTURE_MAG_FILTER, GL_LINEAR = 0x2801, 0x2800, 0x2601
GL_TEXTURE_MAX_LEVEL, GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T = 0x813D, 0x2802, 0x2803
GL_REPEAT, GL_CLAMP_TO_EDGE = 0x2901, 0x812F
OVERLAYS = 3  # depth, stretch, grid: PanoView's order

VERTEX = """#version 330 core
void main() {  // one triangle covering the view
    vec2 corner = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    gl_Position = vec4(corner, 0.0, 1.0);
}
"""

FRAGMENT = """#version 330 core
uniform sampler2D pano;
uniform sampler2D overlay0, overlay1, overlay2;
uniform int overlays;       // how many of them are drawn, in order
uniform vec2 size;          // the framebuffer's pixels
uniform float focal;        // pixels
uniform vec4 turn;          // cos, sin of the pitch; cos, sin of the yaw
out vec4 colour;
const float PI = 3.14159265358979;

void main() {
    // geometry.perspective's camera: right, up from the pixel; pitch about the right axis.
    float right = (gl_FragCoord.x - 0.5 * size.x) / focal;
    float up = (gl_FragCoord.y - 0.5 * size.y) / focal;
    float fwd = turn.x - up * turn.y;
    float vert = turn.y + up * turn.x;
    float x = fwd * turn.z - right * turn.w;
    float y = fwd * turn.w + right * turn.z;
    // Texture s = (yaw + 180°) / 360°, t = (90° − pitch) / 180° of the ray: pixel centres at
    // (u + ½) / W as the CPU's remap has them; s repeats (longitude), t clamps (the poles).
    vec2 st = vec2(atan(y, x) / (2.0 * PI) + 0.5, 0.5 - atan(vert, length(vec2(x, y))) / PI);
    vec3 c = texture(pano, st).rgb;
    vec4 o;  // samplers cannot be indexed by a loop's variable in GLSL 3.30
    if (overlays > 0) { o = texture(overlay0, st); c = mix(c, o.rgb, o.a); }
    if (overlays > 1) { o = texture(overlay1, st); c = mix(c, o.rgb, o.a); }
    if (overlays > 2) { o = texture(overlay2, st); c = mix(c, o.rgb, o.a); }
    colour = vec4(c, 1.0);
}
"""


# Renderers that draw on the CPU: the shader costs them far more than the CPU path's
# remap (Mesa's llvmpipe here: 85 ms a 1280×720 frame against 15–30), so they are not used
# unless asked for.
SOFTWARE = ("llvmpipe", "softpipe", "swrast", "swiftshader", "software", "gdi generic",
            "basic render")


def chosen() -> bool:
    """Whether a PanoView draws on the GPU: UNROLL_VIEWER=cpu never, =gpu wherever an
    OpenGL 3.3 context can be made (software renderers too), otherwise (auto) where one can
    be made on a hardware renderer."""
    asked = os.environ.get("UNROLL_VIEWER", "auto").strip().lower()
    if asked == "cpu":
        return False
    name = renderer()
    if name is None:
        return False
    return asked == "gpu" or not any(word in name.lower() for word in SOFTWARE)


@lru_cache(maxsize=1)
def renderer() -> str | None:
    """The OpenGL renderer's name, or None where no OpenGL 3.3 desktop context can be made
    for a widget (Qt's offscreen and minimal platforms draw widgets on the CPU only)."""
    if QGuiApplication.platformName() in ("offscreen", "minimal", "vnc", "linuxfb"):
        return None
    context = QOpenGLContext()
    context.setFormat(_format())
    if not context.create():
        return None
    surface = QOffscreenSurface()
    surface.setFormat(context.format())
    surface.create()
    try:
        if not surface.isValid() or not context.makeCurrent(surface):
            return None
        if context.isOpenGLES() or context.format().version() < (3, 3):
            return None
        return str(context.functions().glGetString(GL_RENDERER) or "unknown")
    finally:
        context.doneCurrent()
        surface.destroy()


def _format() -> QSurfaceFormat:
    fmt = QSurfaceFormat()
    fmt.setVersion(3, 3)
    fmt.setProfile(QSurfaceFormat.CoreProfile)
    fmt.setDepthBufferSize(0)
    fmt.setStencilBufferSize(8)  # QPainter's clipping on the framebuffer
    return fmt


class GpuSurface(QOpenGLWidget):
    """Draws `view`'s frame (a PanoView) with OpenGL, then its QPainter decorations."""

    def __init__(self, view) -> None:
        super().__init__(view)
        self.setFormat(_format())
        self.setAttribute(Qt.WA_TransparentForMouseEvents)
        self.setFocusPolicy(Qt.NoFocus)
        self._view = view
        self._program: QOpenGLShaderProgram | None = None
        self._vao: QOpenGLVertexArrayObject | None = None
        self._textures: dict[int, tuple[np.ndarray, int]] = {}  # id(level): (level, GL name)
        self.max_texture = 0
        self.frames = 0

    # -- GL lifetime -------------------------------------------------------------------------
    def initializeGL(self) -> None:
        # A new context (first show, or the widget moved to another window): what the old
        # one held went with it.
        self._textures.clear()
        self._program = self._vao = None
        program = QOpenGLShaderProgram(self)
        if not (program.addShaderFromSourceCode(QOpenGLShader.Vertex, VERTEX)
                and program.addShaderFromSourceCode(QOpenGLShader.Fragment, FRAGMENT)
                and program.link()):
            self._give_up(f"the viewer's shader did not build: {program.log().strip()}")
            return
        self._program = program
        self._vao = QOpenGLVertexArrayObject(self)
        self._vao.create()
        self.max_texture = int(self.context().functions().glGetIntegerv(GL_MAX_TEXTURE_SIZE))
        self.context().aboutToBeDestroyed.connect(self.release_textures)
        app = QCoreApplication.instance()
        if app is not None:
            app.aboutToQuit.connect(self.release_textures)

    def release_textures(self) -> None:
        """Free the panoramas' textures (again uploaded when next drawn)."""
        if self._textures and self.context() is not None:
            self.makeCurrent()
            self._forget_all_but([])
            self.doneCurrent()
        self._textures.clear()

    def _give_up(self, why: str) -> None:
        log.warning("%s; the viewer draws on the CPU", why)
        self._view.gpu_failed(why)

    # -- drawing -----------------------------------------------------------------------------
    def paintGL(self) -> None:
        view = self._view
        # A painter on the framebuffer itself, not on the widget: QWidget.grab() redirects a
        # widget's painters to its image and then lays the framebuffer over them.
        ratio = self.devicePixelRatioF()
        device = QOpenGLPaintDevice(int(self.width() * ratio), int(self.height() * ratio))
        device.setDevicePixelRatio(ratio)
        p = QPainter(device)
        try:
            level = view.gpu_frame_level()
            if self._program is None or level is None:
                view.paint_frame(p)  # placeholder, flat view, walk: the CPU's painting
                return
            start = time.perf_counter()
            p.beginNativePainting()
            try:
                self._draw(view, *level)
            finally:
                p.endNativePainting()
            view.last_frame_ms = (time.perf_counter() - start) * 1000  # issued, not finished
            view.paint_decorations(p)
            self.frames += 1
        finally:
            p.end()

    def _draw(self, view, pano: np.ndarray, overlays: list[np.ndarray]) -> None:
        gl = self.context().functions()
        self._forget_all_but(view.shown_levels())
        textures = [self._texture(a) for a in [pano, *overlays[:OVERLAYS]]]
        if any(t is None for t in textures):
            return
        ratio = self.devicePixelRatioF()
        width, height = self.width() * ratio, self.height() * ratio
        program = self._program
        program.bind()
        self._vao.bind()
        for unit, texture in enumerate(textures):
            gl.glActiveTexture(GL_TEXTURE0 + unit)
            gl.glBindTexture(GL_TEXTURE_2D, texture)
        program.setUniformValue1i(program.uniformLocation("pano"), 0)
        for i in range(OVERLAYS):
            program.setUniformValue1i(program.uniformLocation(f"overlay{i}"),
                                      min(i + 1, len(textures) - 1))
        program.setUniformValue1i(program.uniformLocation("overlays"), len(textures) - 1)
        program.setUniformValue(program.uniformLocation("size"), float(width), float(height))
        focal = (width / 2.0) / math.tan(math.radians(view.hfov) / 2.0)
        program.setUniformValue1f(program.uniformLocation("focal"), float(focal))
        pitch, yaw = math.radians(view.pitch), math.radians(view.yaw)  # once, not per pixel
        program.setUniformValue(program.uniformLocation("turn"), math.cos(pitch),
                                math.sin(pitch), math.cos(yaw), math.sin(yaw))
        gl.glDrawArrays(GL_TRIANGLES, 0, 3)
        for unit in reversed(range(len(textures))):  # unit 0 active again, as QPainter has it
            gl.glActiveTexture(GL_TEXTURE0 + unit)
            gl.glBindTexture(GL_TEXTURE_2D, 0)
        self._vao.release()
        program.release()

    def _forget_all_but(self, levels: list[np.ndarray]) -> None:
        """Delete the textures of levels no longer shown (another scene's, or its overlays'
        once turned off); the shown panorama's other levels stay for the next zoom."""
        shown = {id(level): level for level in levels}
        old = [key for key, (level, _) in self._textures.items() if shown.get(key) is not level]
        if old:
            names = np.array([self._textures.pop(key)[1] for key in old], np.uint32)
            self.context().functions().glDeleteTextures(len(names), names)

    def _texture(self, image: np.ndarray) -> int | None:
        """The texture of a BGRA mip level: uploaded on first use, kept while it lives (raw
        GL names, not QOpenGLTexture: those warn when Python frees them after their context)."""
        key = id(image)
        held = self._textures.get(key)
        if held is not None and held[0] is image:
            return held[1]
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 4:
            self._give_up(f"the viewer's GPU path takes 8-bit BGRA levels, not "
                          f"{image.dtype} {image.shape}")
            return None
        if max(image.shape[:2]) > self.max_texture:
            self._give_up(f"a {image.shape[1]}×{image.shape[0]} level is larger than this "
                          f"GPU's textures ({self.max_texture})")
            return None
        gl = self.context().functions()
        name = np.zeros(1, np.uint32)
        gl.glGenTextures(1, name)
        pixels = np.ascontiguousarray(image)
        gl.glBindTexture(GL_TEXTURE_2D, int(name[0]))
        gl.glPixelStorei(GL_UNPACK_ALIGNMENT, 4)
        gl.glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, pixels.shape[1], pixels.shape[0], 0,
                        GL_BGRA, GL_UNSIGNED_BYTE, pixels)
        for parameter, value in ((GL_TEXTURE_MIN_FILTER, GL_LINEAR),
                                 (GL_TEXTURE_MAG_FILTER, GL_LINEAR),
                                 (GL_TEXTURE_MAX_LEVEL, 0),
                                 (GL_TEXTURE_WRAP_S, GL_REPEAT),          # longitude
                                 (GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE)):  # the poles
            gl.glTexParameteri(GL_TEXTURE_2D, parameter, value)
        gl.glBindTexture(GL_TEXTURE_2D, 0)
        self._textures[key] = (image, int(name[0]))
        return int(name[0])
