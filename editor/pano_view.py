"""An interactive 360° viewer: look around, zoom, hotspots, overlays, walking.

Drag to look, wheel to zoom the field of view, arrow keys to turn, +/- to zoom,
Space toggles the flat equirectangular view. Hotspots (one per linked scene)
are drawn on the floor where the neighbour stands; clicking one emits
`hotspotActivated`. Frames are rendered on the CPU by a ViewSampler (perspective_view's
maps, into arrays it keeps) from an opaque BGRA mip level that matches the zoom; while a
drag moves the view they are drawn at DRAG_SCALE and enlarged, then in full.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt, QTimer, Signal
from PySide6.QtGui import QColor, QImage, QPainter
from PySide6.QtWidgets import QSizePolicy, QWidget

from .geometry import walk
from .geometry.equirect import directions
from .world.model import Hotspot
from .geometry.perspective import ViewSampler, opaque_bgra, perspective_coords, view_directions
from .restoration.restore import missing_detail
from .qt import gpu_view, view_decorations as decorations
from .qt.gpu_view import GpuSurface

MAX_RENDER_WIDTH = 1600
WALK_RENDER_WIDTH = 800
WALK_SECONDS = 0.9
DRAG_SCALE = 0.5   # a dragged view's frames, at this fraction of the size (a quarter of
SETTLE_MS = 150    # the pixels); the full frame once the drag stops or rests this long
ACCENT = QColor(64, 156, 255)


def _to_qimage(a: np.ndarray, copy: bool = True) -> QImage:
    """A QImage of a BGR or BGRA frame. The colour channels of an opaque BGRA frame (what
    render_frame gives) are shown as they are, RGB32; `copy=False` then shares the pixels
    (the caller keeps the array alive while the image is drawn)."""
    full = a.base
    if (a.ndim == 3 and a.shape[2] == 3 and a.strides[1:] == (4, 1)
            and isinstance(full, np.ndarray) and full.shape == a.shape[:2] + (4,)
            and full.flags.c_contiguous):
        image = QImage(full.data, a.shape[1], a.shape[0], full.strides[0], QImage.Format_RGB32)
        return image.copy() if copy else image
    a = np.ascontiguousarray(a)
    if a.ndim == 3 and a.shape[2] == 4:
        return QImage(a.data, a.shape[1], a.shape[0], a.strides[0], QImage.Format_ARGB32).copy()
    return QImage(a.data, a.shape[1], a.shape[0], a.strides[0], QImage.Format_BGR888).copy()


def stretch_overlay(stretch: np.ndarray) -> np.ndarray:
    """BGRA overlay: red where detail is missing (magnified), blue where squeezed."""
    lost = missing_detail(stretch)
    squeezed = np.clip(np.log2(np.clip(stretch, 1.0, None)) / 2.0, 0, 1)
    out = np.zeros(stretch.shape + (4,), np.uint8)
    out[..., 2] = 255 * (lost > 0)
    out[..., 0] = 255 * (lost == 0)
    out[..., 3] = np.rint(np.maximum(lost * 120, squeezed * 70)).astype(np.uint8)
    return out


def depth_overlay(depth: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    """BGRA overlay of log distance (turbo: red near, blue far; the sky left clear) and the
    (near, far) distances its colour scale spans (5th and 95th percentiles)."""
    finite = np.isfinite(depth)
    if not finite.any():
        return np.zeros(depth.shape + (4,), np.uint8), (1.0, 1.0)
    logd = np.log(np.where(finite, depth, 1.0))
    lo, hi = np.percentile(logd[finite], [5, 95])
    t = np.clip((logd - lo) / max(hi - lo, 1e-6), 0, 1)
    colour = cv2.applyColorMap(np.rint(255 * (1 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)
    out = np.dstack([colour, np.where(finite, 160, 0).astype(np.uint8)])
    return out, (float(np.exp(lo)), float(np.exp(hi)))


def grid_overlay(height: int, step_deg: int = 30) -> np.ndarray:
    """BGRA overlay of yaw/pitch lines every `step_deg` (the equator and north brighter)."""
    w = 2 * height
    out = np.zeros((height, w, 4), np.uint8)
    for yaw in range(-180, 180, step_deg):
        x = int(round((yaw + 180) / 360 * w)) % w
        out[:, max(0, x - 1):x + 1] = (255, 255, 255, 200 if yaw == 0 else 110)
    for pitch in range(-90 + step_deg, 90, step_deg):
        y = int(round((90 - pitch) / 180 * height))
        out[max(0, y - 1):y + 1] = (255, 255, 255, 200 if pitch == 0 else 110)
    return out


@dataclass(frozen=True)
class Levels:
    """What a PanoView draws from: mip pyramids of a panorama and of its overlays. Made once
    (in a worker, when large) and shared by the views that show them."""

    image: list[np.ndarray]
    stretch: list[np.ndarray]  # of the stretch overlay; empty without a stretch map
    grid: list[np.ndarray]
    depth: tuple | list = ()      # of the depth overlay; empty without depth
    depth_range: tuple[float, float] = (1.0, 1.0)

    @classmethod
    def of(cls, pano: np.ndarray, stretch: np.ndarray | None = None,
           depth: np.ndarray | None = None) -> "Levels":
        shaded, span = depth_overlay(depth) if depth is not None else (None, (1.0, 1.0))
        return cls(image_pyramid(pano), _pyramid(stretch_overlay(stretch)) if stretch is not None
                   else [], _pyramid(grid_overlay(pano.shape[0])),
                   _pyramid(shaded) if shaded is not None else [], span)


class PanoView(QWidget):
    USES_GPU = True  # where gpu_view.chosen(); False in views that make their frames otherwise
    viewChanged = Signal(float, float, float)  # yaw, pitch, hfov
    hotspotActivated = Signal(str)
    walkFinished = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)
        self.setMinimumSize(320, 200)
        self.setFocusPolicy(Qt.StrongFocus)
        self.setMouseTracking(True)
        self.yaw, self.pitch, self.hfov = 0.0, 0.0, 90.0
        self.flat = False
        self.show_stretch = False
        self.show_grid = False
        self.show_depth = False
        self._depth_levels: list[np.ndarray] = []
        self.depth_range = (1.0, 1.0)
        self.placeholder_text = "No scene selected"
        self._levels: list[np.ndarray] = []
        self._stretch_levels: list[np.ndarray] = []
        self._grid_levels: list[np.ndarray] = []
        self.hotspots: list[Hotspot] = []
        self.banner = ""  # e.g. "Preview": says that what is shown is not the scene
        self._drag: tuple | None = None
        self._hover: str | None = None
        self._frame: QImage | None = None
        self._pixels: np.ndarray | None = None
        self._sampler = ViewSampler()
        self._settle = QTimer(self)  # runs while a drag moves the view: frames are smaller
        self._settle.setSingleShot(True)
        self._settle.setInterval(SETTLE_MS)
        self._settle.timeout.connect(self.update)
        self._frame_key = None
        self._walk: dict | None = None
        self._timer = QTimer(self)
        self._timer.setInterval(15)
        self._timer.timeout.connect(self._walk_tick)
        self.last_frame_ms = 0.0
        self.gpu_failure = ""
        self._gpu = GpuSurface(self) if self.USES_GPU and gpu_view.chosen() else None

    # -- content -----------------------------------------------------------------------------
    def set_panorama(self, pano: np.ndarray | None, hotspots: list[Hotspot] = (),
                     stretch: np.ndarray | None = None, banner: str = "",
                     depth: np.ndarray | None = None) -> None:
        self.set_levels(Levels.of(pano, stretch, depth) if pano is not None else None,
                        hotspots, banner)

    def set_levels(self, levels: Levels | None, hotspots: list[Hotspot] = (),
                   banner: str = "") -> None:
        """Show ready-made pyramids (None: nothing); the view direction stays."""
        self._levels = levels.image if levels is not None else []
        self._stretch_levels = levels.stretch if levels is not None else []
        self._grid_levels = levels.grid if levels is not None else []
        self._depth_levels = list(levels.depth) if levels is not None else []
        self.depth_range = levels.depth_range if levels is not None else (1.0, 1.0)
        self.hotspots = list(hotspots)
        self.banner = banner
        self._frame_key = None
        self.update()

    def set_hotspots(self, hotspots: list[Hotspot]) -> None:
        """New hotspots on the same panorama (links added, removed or renamed)."""
        self.hotspots = list(hotspots)
        if self._hover not in {h.target for h in self.hotspots}:
            self._hover = None
        self.update()

    @property
    def panorama(self) -> np.ndarray | None:
        """The panorama shown, full size (BGR)."""
        return _colour(self._levels[0]) if self._levels else None

    @property
    def has_stretch(self) -> bool:
        return bool(self._stretch_levels)

    @property
    def has_depth(self) -> bool:
        return bool(self._depth_levels)

    def set_view(self, yaw: float, pitch: float | None = None, hfov: float | None = None,
                 emit: bool = True) -> None:
        yaw = (yaw + 180.0) % 360.0 - 180.0
        pitch = self.pitch if pitch is None else float(np.clip(pitch, -89.9, 89.9))
        hfov = self.hfov if hfov is None else float(np.clip(hfov, 20.0, 150.0))
        if (yaw, pitch, hfov) == (self.yaw, self.pitch, self.hfov):
            return
        self.yaw, self.pitch, self.hfov = yaw, pitch, hfov
        self.update()
        if emit:
            self.viewChanged.emit(self.yaw, self.pitch, self.hfov)

    def set_flat(self, flat: bool) -> None:
        self.flat = bool(flat)
        self._frame_key = None
        self.update()

    def set_overlays(self, stretch: bool | None = None, grid: bool | None = None,
                     depth: bool | None = None) -> None:
        if depth is not None:
            self.show_depth = depth
        if stretch is not None:
            self.show_stretch = stretch
        if grid is not None:
            self.show_grid = grid
        self._frame_key = None
        self.update()

    # -- rendering ---------------------------------------------------------------------------
    def render_size(self) -> tuple[int, int]:
        w, h = max(1, self.width()), max(1, self.height())
        scale = min(1.0, MAX_RENDER_WIDTH / w)
        return max(16, int(w * scale)), max(16, int(h * scale))

    def _level_index(self, width: int, fov: float) -> int:
        """The smallest pyramid level that still has a source pixel per view pixel."""
        wanted = width * 360.0 / fov  # source columns the view would need
        index = 0
        for i, lv in enumerate(self._levels[1:], 1):
            if lv.shape[1] >= wanted:
                index = i
        return index

    def _overlays(self):
        return [levels for enabled, levels in ((self.show_depth, self._depth_levels),
                                               (self.show_stretch, self._stretch_levels),
                                               (self.show_grid, self._grid_levels))
                if enabled and levels]

    def render_frame(self) -> np.ndarray | None:
        """The current view as a BGR array (what paintEvent shows, minus vector overlays); of
        opaque BGRA levels (image_pyramid's), a view of the BGRA frame's colour channels."""
        return self._render(shared=False)

    def _render(self, shared: bool, size: tuple[int, int] | None = None) -> np.ndarray | None:
        """render_frame's frame, `size` (default render_size()); `shared`: in the sampler's
        arrays (paintEvent's: valid until the next render but one), else a fresh array."""
        if not self._levels:
            return None
        if self.flat:
            return self._flat_frame()
        w, h = size or self.render_size()
        i = self._level_index(w, self.hfov)
        pano = self._levels[i]
        # Interpolated: a drag's new pitch each frame costs a coarse trace (≤ 0.6 px).
        u, v = self._sampler.coords(pano.shape, self.yaw, self.pitch, self.hfov, w, h)
        frame = self._sampler.sample(pano, u, v) if shared \
            else cv2.remap(pano, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        for levels in self._overlays():
            overlay = levels[min(i, len(levels) - 1)]
            if overlay.shape[:2] != pano.shape[:2]:
                ou, ov = perspective_coords(overlay.shape, self.yaw, self.pitch, self.hfov, w, h,
                                            True)
            else:
                ou, ov = u, v
            frame = _blend(frame, cv2.remap(overlay, ou, ov, cv2.INTER_LINEAR,
                                            borderMode=cv2.BORDER_WRAP))
        return _colour(frame)

    def _flat_frame(self) -> np.ndarray:
        """The whole panorama, rolled so that the view's yaw is in the middle."""
        w = self.render_size()[0]
        pano = self._levels[self._level_index(w, 360.0)]
        frame = cv2.resize(pano, (w, w // 2), interpolation=cv2.INTER_AREA)
        for levels in self._overlays():
            frame = _blend(frame, cv2.resize(levels[0], (w, w // 2), interpolation=cv2.INTER_AREA))
        return _colour(np.roll(frame, -int(round(self.yaw / 360.0 * w)), axis=1))

    def _image_rect(self) -> QRectF:
        if self.flat:
            w = self.width()
            h = w / 2
            if h > self.height():
                h = self.height()
                w = 2 * h
            return QRectF((self.width() - w) / 2, (self.height() - h) / 2, w, h)
        return QRectF(0, 0, self.width(), self.height())

    def update(self, *args) -> None:
        """Ask for a repaint: of the GPU surface when it draws the view (Qt recomposes a
        QOpenGLWidget under a repainted parent from its last frame, without drawing anew)."""
        if getattr(self, "_gpu", None) is not None:
            self._gpu.update()
        else:
            super().update(*args)

    def paintEvent(self, event):
        if self._gpu is not None:
            return  # the GPU surface, a child filling the view, draws it all
        p = QPainter(self)
        self.paint_frame(p)

    def resizeEvent(self, event):
        super().resizeEvent(event)
        if self._gpu is not None:
            self._gpu.setGeometry(self.rect())

    def paint_frame(self, p: QPainter) -> None:
        """Everything the view shows, drawn on the CPU."""
        p.fillRect(self.rect(), QColor(18, 19, 22))
        if self._walk is not None and self._walk.get("frame") is not None:
            p.setRenderHint(QPainter.SmoothPixmapTransform)
            p.drawImage(QRectF(self.rect()), self._walk["frame"])
            return
        if not self._levels:
            p.setPen(QColor(150, 150, 150))
            p.drawText(self.rect(), Qt.AlignCenter, self.placeholder_text)
            return
        size = full = self.render_size()
        if self._settle.isActive() and not self.flat:  # a drag is moving the view
            size = (max(16, int(full[0] * DRAG_SCALE)), max(16, int(full[1] * DRAG_SCALE)))
        key = (self.yaw, self.pitch, self.hfov, self.flat, self.show_stretch, self.show_grid,
               self.show_depth, size)
        if key != self._frame_key:
            t = time.perf_counter()
            self._pixels = self._render(True, size)  # kept: the image shares its pixels
            if size != full:  # enlarged here: Qt's filtered scaling costs more than the frame
                self._pixels = _enlarged(self._pixels, full)
            self._frame = _to_qimage(self._pixels, copy=False)
            self.last_frame_ms = (time.perf_counter() - t) * 1000
            self._frame_key = key
        p.setRenderHint(QPainter.SmoothPixmapTransform)
        p.drawImage(self._image_rect(), self._frame)
        self.paint_decorations(p)

    def paint_decorations(self, p: QPainter) -> None:
        """What is drawn over a frame: hotspots, compass, banner, the depth legend."""
        p.setRenderHint(QPainter.Antialiasing)
        decorations.paint_hotspots(self, p)
        if not self.flat:
            decorations.paint_compass(self, p)
        if self.banner:
            decorations.paint_banner(self, p)
        if self.show_depth and self._depth_levels:
            decorations.paint_depth_legend(self, p)

    # -- the GPU path (qt/gpu_view.py) ---------------------------------------------------------
    @property
    def drawn_by_gpu(self) -> bool:
        return self._gpu is not None

    def gpu_frame_level(self) -> tuple[np.ndarray, list[np.ndarray]] | None:
        """The mip level and overlay levels the GPU draws a perspective frame from, or None
        where the CPU's painting is wanted (no scene, the flat view, a walk)."""
        if not self._levels or self.flat or self._walk is not None:
            return None
        w = max(16, int(self.width() * self.devicePixelRatioF()))
        i = self._level_index(w, self.hfov)
        limit = self._gpu.max_texture if self._gpu is not None else 0
        while limit and i + 1 < len(self._levels) and self._levels[i].shape[1] > limit:
            i += 1
        return self._levels[i], [levels[min(i, len(levels) - 1)] for levels in self._overlays()]

    def shown_levels(self) -> list[np.ndarray]:
        """Every mip level of what is shown: the panorama and its overlays that are on."""
        return [level for levels in [self._levels, *self._overlays()] for level in levels]

    def gpu_failed(self, why: str) -> None:
        """The GPU path gave up (gpu_view says why in the log): draw on the CPU from now."""
        self.gpu_failure = why
        if self._gpu is not None:
            self._gpu.hide()
            self._gpu.deleteLater()
            self._gpu = None
        self._frame_key = None
        self.update()

    def project(self, yaw: float, pitch: float) -> QPointF | None:
        """Widget position of a direction, or None when it is behind the camera."""
        if self.flat:
            r = self._image_rect()
            return QPointF(r.left() + (yaw - self.yaw + 180) % 360 / 360 * r.width(),
                           r.top() + (90 - pitch) / 180 * r.height())
        d = directions(yaw, pitch)
        y0, p0 = math.radians(self.yaw), math.radians(self.pitch)
        fwd = np.array([math.cos(p0) * math.cos(y0), math.cos(p0) * math.sin(y0), math.sin(p0)])
        right = np.array([-math.sin(y0), math.cos(y0), 0.0])
        up = np.cross(fwd, right)
        z = d @ fwd
        if z <= 0.05:
            return None
        focal = (self.width() / 2) / math.tan(math.radians(self.hfov) / 2)
        return QPointF(self.width() / 2 + focal * (d @ right) / z,
                       self.height() / 2 - focal * (d @ up) / z)

    # -- interaction -------------------------------------------------------------------------
    @property
    def hovered(self) -> str | None:
        """The target of the hotspot under the mouse."""
        return self._hover

    def hotspot_at(self, pos: QPointF) -> str | None:
        for hs in self.hotspots:
            pt = self.project(hs.yaw, hs.pitch)
            if pt is not None and (pt - pos).manhattanLength() < 26:
                return hs.target
        return None

    def mousePressEvent(self, e):
        self.setFocus()
        if self._walk is not None:
            return
        if e.button() == Qt.LeftButton:
            self._drag = (e.position(), self.yaw, self.pitch, False)

    def mouseMoveEvent(self, e):
        if self._drag is not None:
            start, yaw0, pitch0, _ = self._drag
            d = e.position() - start
            if d.manhattanLength() > 3:
                self._drag = (start, yaw0, pitch0, True)
            if self.flat:
                deg = 360.0 / max(1, self._image_rect().width())
                self.set_view(yaw0 - d.x() * deg)
            else:
                if self._drag[3]:
                    self._settle.start()
                deg = self.hfov / max(1, self.width())
                self.set_view(yaw0 - d.x() * deg, pitch0 + d.y() * deg)
            return
        hover = self.hotspot_at(e.position())
        if hover != self._hover:
            self._hover = hover
            self.setCursor(Qt.PointingHandCursor if hover else Qt.OpenHandCursor)
            self.update()

    def mouseReleaseEvent(self, e):
        drag, self._drag = self._drag, None
        if self._settle.isActive():
            self._settle.stop()
            self.update()  # the full frame
        if drag is not None and not drag[3]:
            target = self.hotspot_at(e.position())
            if target is not None:
                self.hotspotActivated.emit(target)

    def wheelEvent(self, e):
        self.set_view(self.yaw, None, self.hfov * 0.999 ** e.angleDelta().y())

    def keyPressEvent(self, e):
        k = e.key()
        step = self.hfov / 12
        if k == Qt.Key_Left:
            self.set_view(self.yaw - step)
        elif k == Qt.Key_Right:
            self.set_view(self.yaw + step)
        elif k == Qt.Key_Up:
            self.set_view(self.yaw, self.pitch + step)
        elif k == Qt.Key_Down:
            self.set_view(self.yaw, self.pitch - step)
        elif k in (Qt.Key_Plus, Qt.Key_Equal):
            self.set_view(self.yaw, None, self.hfov / 1.15)
        elif k == Qt.Key_Minus:
            self.set_view(self.yaw, None, self.hfov * 1.15)
        elif k == Qt.Key_Space:
            self.set_flat(not self.flat)
        else:
            super().keyPressEvent(e)

    # -- walking -----------------------------------------------------------------------------
    @property
    def walking(self) -> bool:
        return self._walk is not None

    def walk_to(self, target_id: str, target_pano: np.ndarray, yaw: float, distance: float,
                source_proxy: walk.Surface, target_proxy: walk.Surface,
                seconds: float = WALK_SECONDS) -> None:
        """Play the walking transition towards a neighbour through each scene's surface
        (depth or proxy), then emit walkFinished."""
        if not self._levels or self.flat:
            self.walkFinished.emit(target_id)
            return
        w, h = self.render_size()
        scale = min(1.0, WALK_RENDER_WIDTH / w)
        rw, rh = max(16, int(w * scale)), max(16, int(h * scale))
        rays = view_directions(self.yaw, self.pitch, self.hfov, rw, rh)
        src = self._levels[self._level_index(rw, self.hfov)]
        dst = image_pyramid(target_pano)
        dst = next((l for l in dst if l.shape[1] <= src.shape[1] * 1.01), dst[-1])
        plan = walk.plan_walk(src, dst, rays, yaw, distance, source_proxy, target_proxy)
        self._walk = {"plan": plan, "t0": time.perf_counter(), "seconds": seconds,
                      "target": target_id, "frame": None, "frames": 0}
        self._walk_tick()
        self._timer.start()

    def _walk_tick(self) -> None:
        if self._walk is None:
            return
        t = (time.perf_counter() - self._walk["t0"]) / self._walk["seconds"]
        self._walk["frame"] = _to_qimage(walk.walk_frame(self._walk["plan"], min(t, 1.0)))
        self._walk["frames"] += 1
        self.update()
        if t >= 1.0:
            self.finish_walk()

    def finish_walk(self) -> None:
        if self._walk is None:
            return
        target = self._walk["target"]
        self.last_walk_frames = self._walk["frames"]
        self._timer.stop()
        self._walk = None
        self.walkFinished.emit(target)


def _pyramid(image: np.ndarray, min_width: int = 256) -> list[np.ndarray]:
    levels = [image]
    while levels[-1].shape[1] // 2 >= min_width:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def image_pyramid(image: np.ndarray) -> list[np.ndarray]:
    """The mip levels a PanoView draws a panorama from (opaque BGRA: see opaque_bgra)."""
    return _pyramid(opaque_bgra(image))


def _enlarged(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """`frame` (render_frame's) at `size`, bilinear."""
    base = frame.base
    whole = base if isinstance(base, np.ndarray) and base.shape == frame.shape[:2] + (4,) \
        else frame
    return _colour(cv2.resize(whole, size, interpolation=cv2.INTER_LINEAR))


def _colour(frame: np.ndarray) -> np.ndarray:
    """The BGR channels of an opaque BGRA frame (a view); other frames as they are."""
    return frame[..., :3] if frame.ndim == 3 and frame.shape[2] == 4 else frame


def _blend(frame: np.ndarray, overlay_bgra: np.ndarray) -> np.ndarray:
    """`frame` (BGR, or opaque BGRA: its alpha stays) under a BGRA overlay."""
    alpha = overlay_bgra[..., 3:4].astype(np.float32) / 255.0
    colour = frame[..., :3].astype(np.float32) * (1 - alpha) \
        + overlay_bgra[..., :3].astype(np.float32) * alpha
    out = frame.copy()
    out[..., :3] = np.clip(colour, 0, 255).astype(np.uint8)
    return out
