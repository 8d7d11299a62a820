"""The world as an editable graph on a grid (a QGraphicsView that mirrors the model).

The view never edits the world: it emits requests (spawn, move, connect,
delete, ...) that the window turns into undo commands, and it redraws from the
model's events. A drag shows where the scene will go and asks for the move once,
on release, so a whole drag is one undo step.

Mouse: click selects; drag a scene to move it to another cell; Ctrl+drag from a
scene to an empty cell, or click a "+" cell next to the selection, spawns a
neighbour there (yaw and step from the offset); right click a "+" cell for a menu
(spawn here, with the step; add a panorama here); Shift+drag from one scene to
another connects them; Alt+click on empty space spawns off-grid in that direction
(while Alt is held a line and a label show the step first, and the selection stays);
drag on the background pans; the wheel zooms. Keys: arrows (select the neighbour
that way), Delete, F2 (rename), F (fit all), Home (the start scene).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from PySide6.QtCore import QLineF, QPointF, QRectF, QSizeF, Qt, Signal
from PySide6.QtGui import (QColor, QCursor, QFont, QImage, QPainter, QPainterPath, QPen,
                           QPixmap, QPolygonF)
from PySide6.QtWidgets import (QGraphicsItem, QGraphicsLineItem, QGraphicsObject,
                               QGraphicsPathItem, QGraphicsScene, QGraphicsView, QWidget)

from .qt.bridge import WorldBridge
from .qt.grid_menus import empty_cell_menu, ghost_menu, scene_menu
from .qt.grid_detail import (cache_as_thumbnail, card_towards, covering_rect,
                             placeholder_order, watch_jobs)
from .qt.offgrid_aim import OffGridAim
from .qt.status import card_tooltip, depth_warning
from .world.model import CARDINALS, Scene, grid_step, yaw_of_cell_offset

CELL = 160.0
NODE_W, NODE_H = 136.0, 104.0
THUMB_H = 68.0
# Below this scale a card's title is too small to read: it shows its thumbnail only.
THUMBNAIL_ONLY = 0.6
ACCENT = QColor(64, 156, 255)
START = QColor(255, 190, 40)
WARNING = QColor(255, 176, 64)   # the depth badge: its depth disagrees with its neighbours
# Centre to centre, per axis, an off-grid card keeps this far from every other card: the
# bounding rects stay 8 px apart (on-grid cards, a CELL apart, already are).
CLEAR_X, CLEAR_Y = NODE_W + 16, NODE_H + 16


@dataclass(frozen=True)
class Pending:
    """A scene a job is making: where the grid draws its placeholder."""

    parent: str
    yaw: float
    step_factor: float       # the move in cells (1 = one grid step)
    cell: tuple[int, int] | None
    title: str = "Spawning…"


def bgr_to_qimage(array: np.ndarray) -> QImage:
    """A QImage that owns a copy of an 8-bit BGR (or gray) array."""
    a = np.ascontiguousarray(array)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    h, w = a.shape[:2]
    return QImage(a.data, w, h, a.strides[0], QImage.Format_BGR888).copy()


def cell_to_pos(cell) -> QPointF:
    return QPointF(cell[0] * CELL, cell[1] * CELL)


def pos_to_cell(pos: QPointF) -> tuple[int, int]:
    return (round(pos.x() / CELL), round(pos.y() / CELL))


def free_spot(ideal: QPointF, taken: list[QPointF]) -> QPointF:
    """The point nearest `ideal` where a card overlaps none of the cards centred at `taken`.

    Each taken card keeps a box of half-size CLEAR_X × CLEAR_Y clear of other centres, so
    the nearest free point is `ideal` itself or on a box edge: straight across from `ideal`,
    or at a corner where a vertical and a horizontal edge meet (only edges that touch can
    meet, which keeps the candidates few). Only cards near `ideal` can matter: the search
    widens until the spot found is provably clear of the rest. Ties go to the first
    candidate, so the same world is always laid out the same way."""
    x0, y0 = ideal.x(), ideal.y()
    cards = np.array([(p.x(), p.y()) for p in taken], float).reshape(-1, 2)
    reach = math.hypot(CLEAR_X, CLEAR_Y)  # a card farther than spot + reach cannot block it
    side, eps = np.array([-1.0, 1.0]), 1e-6
    radius = 2 * CELL
    while True:
        near = cards[np.hypot(cards[:, 0] - x0, cards[:, 1] - y0) < radius]
        x, y = near[:, 0], near[:, 1]
        v_x, v_y = (x[:, None] + side * CLEAR_X).ravel(), np.repeat(y, 2)  # vertical edges
        h_y, h_x = (y[:, None] + side * CLEAR_Y).ravel(), np.repeat(x, 2)  # horizontal edges
        across_x = v_x[abs(v_y - y0) <= CLEAR_Y + eps]
        across_y = h_y[abs(h_x - x0) <= CLEAR_X + eps]
        v, h = np.nonzero((abs(h_y[None, :] - v_y[:, None]) <= CLEAR_Y + eps)
                          & (abs(v_x[:, None] - h_x[None, :]) <= CLEAR_X + eps))
        cx = np.concatenate([[x0], across_x, np.full(len(across_y), x0), v_x[v]])
        cy = np.concatenate([[y0], np.full(len(across_x), y0), across_y, h_y[h]])
        blocked = ((abs(cx[:, None] - x) < CLEAR_X - eps)
                   & (abs(cy[:, None] - y) < CLEAR_Y - eps)).any(axis=1)
        distance = np.where(blocked, np.inf, np.hypot(cx - x0, cy - y0))
        best = int(np.argmin(distance))  # the first of equals
        if len(near) == len(cards) or distance[best] + reach <= radius:
            return QPointF(float(cx[best]), float(cy[best]))
        radius *= 2


class SceneNode(QGraphicsObject):
    """A scene: thumbnail, title, start marker; a placeholder while it is being made."""

    def __init__(self, grid: "GridView", scene_id: str | None, placeholder_title: str = ""):
        super().__init__()
        self.grid, self.scene_id = grid, scene_id
        self.placeholder_title = placeholder_title
        self.pending: Pending | None = None  # what a placeholder stands for
        self.progress: float | None = None
        self.thumbnail_only = False  # zoomed out past THUMBNAIL_ONLY (grid_detail)
        self.unit = 1.0  # drawn at this scale (and the item scaled back): grid_detail
        self._pixmap: QPixmap | None = None
        self._bounds: tuple[float, QRectF] = (0.0, QRectF())  # (unit, boundingRect)
        self.setFlag(QGraphicsItem.ItemIsSelectable, scene_id is not None)
        self.setFlag(QGraphicsItem.ItemIsMovable, scene_id is not None)
        self.setAcceptHoverEvents(True)
        self.setCursor(Qt.PointingHandCursor)
        self.setZValue(2)
        self._press_pos: QPointF | None = None

    @property
    def is_placeholder(self) -> bool:
        return self.scene_id is None

    @property
    def pressed(self) -> bool:
        """Held by the mouse: the layout leaves it where the drag has it."""
        return self._press_pos is not None

    def boundingRect(self) -> QRectF:
        # Asked twice per card and frame: made once per unit.
        if self._bounds[0] != self.unit:
            u = self.unit
            self._bounds = (u, QRectF((-NODE_W / 2 - 4) * u, (-NODE_H / 2 - 4) * u,
                                      (NODE_W + 8) * u, (NODE_H + 8) * u))
        return self._bounds[1]

    def invalidate(self) -> None:
        self._pixmap = None
        self.update()

    def _thumbnail(self) -> QPixmap | None:
        if self._pixmap is None and self.scene_id is not None:
            scene = self.grid.world.scenes.get(self.scene_id)
            if scene is not None and scene.thumbnail is not None:
                try:
                    self._pixmap = QPixmap.fromImage(bgr_to_qimage(scene.thumbnail.get()))
                except Exception:  # noqa: BLE001 — a damaged thumbnail shows as missing
                    self._pixmap = QPixmap()
        return self._pixmap

    def paint(self, painter: QPainter, option, widget=None) -> None:
        painter.setRenderHint(QPainter.Antialiasing)
        painter.scale(self.unit, self.unit)
        rect = QRectF(-NODE_W / 2, -NODE_H / 2, NODE_W, NODE_H)
        selected = self.isSelected()
        if self.is_placeholder:
            painter.setPen(QPen(ACCENT, 1.5, Qt.DashLine))
            painter.setBrush(QColor(40, 44, 52, 200))
            painter.drawRoundedRect(rect, 8, 8)
            painter.setPen(QColor(220, 220, 220))
            painter.drawText(rect.adjusted(6, 10, -6, -40), Qt.AlignCenter | Qt.TextWordWrap,
                             self.placeholder_title or "Spawning…")
            bar = QRectF(rect.left() + 10, rect.bottom() - 22, rect.width() - 20, 8)
            painter.setPen(Qt.NoPen)
            painter.setBrush(QColor(70, 75, 85))
            painter.drawRoundedRect(bar, 4, 4)
            if self.progress is not None:
                painter.setBrush(ACCENT)
                painter.drawRoundedRect(QRectF(bar.left(), bar.top(),
                                               bar.width() * max(0.02, self.progress),
                                               bar.height()), 4, 4)
            return
        scene = self.grid.world.scenes.get(self.scene_id)
        if scene is None:
            return
        if self.thumbnail_only:
            self._paint_thumbnail_only(painter, rect, scene, selected)
            return
        painter.setPen(QPen(ACCENT if selected else QColor(90, 95, 105), 3 if selected else 1))
        painter.setBrush(QColor(36, 39, 46))
        painter.drawRoundedRect(rect, 8, 8)
        thumb_rect = QRectF(rect.left() + 4, rect.top() + 4, rect.width() - 8, THUMB_H)
        pix = self._thumbnail()
        if pix is not None and not pix.isNull():
            path = QPainterPath()
            path.addRoundedRect(thumb_rect, 5, 5)
            painter.save()
            painter.setClipPath(path)
            painter.drawPixmap(thumb_rect, pix, QRectF(pix.rect()))
            painter.restore()
        else:
            painter.fillRect(thumb_rect, QColor(60, 60, 60))
        painter.setPen(QColor(235, 235, 235))
        font = QFont(painter.font())
        font.setPointSizeF(8.5)
        painter.setFont(font)
        title_rect = QRectF(rect.left() + 6, thumb_rect.bottom() + 2, rect.width() - 12,
                            rect.bottom() - thumb_rect.bottom() - 4)
        text = painter.fontMetrics().elidedText(scene.title, Qt.ElideRight, int(title_rect.width()))
        painter.drawText(title_rect, Qt.AlignVCenter | Qt.AlignLeft, text)
        if self.grid.world.start == self.scene_id:
            self._paint_star(painter, QPointF(rect.right() - 12, rect.top() + 12), 8)
        if scene.cell is None:
            self._paint_tag(painter, thumb_rect.topLeft() + QPointF(4, 4), "off-grid")
        if depth_warning(self.grid.world, self.scene_id):   # the tooltip says what and why
            self._paint_tag(painter, QPointF(thumb_rect.left() + 4, thumb_rect.bottom() - 18),
                            "⚠ depth", WARNING)

    def _paint_thumbnail_only(self, painter: QPainter, rect: QRectF, scene: Scene,
                              selected: bool) -> None:
        """Zoomed out, where a title could not be read: the thumbnail fills the card, an
        off-grid scene has a dashed edge and the start scene a large star."""
        pix = self._thumbnail()
        if pix is not None and not pix.isNull():
            painter.drawPixmap(rect, pix, QRectF(pix.rect()))
        else:
            painter.fillRect(rect, QColor(60, 60, 60))
        dashed = Qt.DashLine if scene.cell is None else Qt.SolidLine
        painter.setBrush(Qt.NoBrush)
        painter.setPen(QPen(ACCENT if selected else QColor(150, 155, 165),
                            8 if selected else 4, dashed))
        painter.drawRect(rect)
        if self.grid.world.start == self.scene_id:
            self._paint_star(painter, QPointF(rect.right() - 22, rect.top() + 22), 20)
        if depth_warning(self.grid.world, self.scene_id):   # a corner, big enough to see
            painter.setPen(Qt.NoPen)
            painter.setBrush(WARNING)
            painter.drawPolygon(QPolygonF([rect.bottomLeft(), rect.bottomLeft() - QPointF(0, 40),
                                           rect.bottomLeft() + QPointF(40, 0)]))

    @staticmethod
    def _paint_star(painter: QPainter, centre: QPointF, r: float) -> None:
        painter.setPen(QPen(QColor(30, 30, 30), 1))
        painter.setBrush(START)
        star = QPainterPath()
        for k in range(10):
            rr = r if k % 2 == 0 else r * 0.45
            a = -math.pi / 2 + k * math.pi / 5
            p = QPointF(centre.x() + rr * math.cos(a), centre.y() + rr * math.sin(a))
            star.moveTo(p) if k == 0 else star.lineTo(p)
        star.closeSubpath()
        painter.drawPath(star)

    def hoverEnterEvent(self, event):
        if self.scene_id in self.grid.world.scenes:  # what the card may be too small to say
            self.setToolTip(card_tooltip(self.grid.world, self.scene_id))
        super().hoverEnterEvent(event)

    @staticmethod
    def _paint_tag(painter: QPainter, top_left: QPointF, text: str,
                   colour: QColor | None = None) -> None:
        """Light text on a dark pill, readable on any thumbnail (a bright sky included)."""
        font = QFont(painter.font())
        font.setPointSizeF(7.5)
        font.setBold(True)
        painter.setFont(font)
        metrics = painter.fontMetrics()
        pill = QRectF(top_left, QSizeF(metrics.horizontalAdvance(text) + 10,
                                       metrics.height() + 2))
        painter.setPen(Qt.NoPen)
        painter.setBrush(QColor(16, 18, 22, 215))
        painter.drawRoundedRect(pill, pill.height() / 2, pill.height() / 2)
        painter.setPen(colour or QColor(240, 240, 240))
        painter.drawText(pill, Qt.AlignCenter, text)

    # -- interaction -------------------------------------------------------------------------
    def mousePressEvent(self, event):
        self._press_pos = self.pos()
        self._mode = "move"
        if event.modifiers() & (Qt.ShiftModifier | Qt.ControlModifier) and not self.is_placeholder:
            self._mode = "connect" if event.modifiers() & Qt.ShiftModifier else "spawn"
            self.grid.begin_rubber(self)
            event.accept()
            return
        super().mousePressEvent(event)

    def mouseMoveEvent(self, event):
        if self._mode in ("connect", "spawn"):
            self.grid.move_rubber(event.scenePos())
            return
        super().mouseMoveEvent(event)

    def mouseReleaseEvent(self, event):
        mode = getattr(self, "_mode", "move")
        self._mode = "move"
        press, self._press_pos = self._press_pos, None
        if mode in ("connect", "spawn"):
            self.grid.end_rubber(self, event.scenePos(), mode)
            return
        super().mouseReleaseEvent(event)
        if not self.is_placeholder and press is not None \
                and (self.pos() - press).manhattanLength() > 4:
            self.grid.node_dropped(self)

    def mouseDoubleClickEvent(self, event):
        if self.scene_id:
            self.grid.activated.emit(self.scene_id)


class LinkItem:
    """An edge between two scenes, a → b (one-way: an arrowhead at its middle). Not an item
    of its own: LinkLayer draws them all."""

    def __init__(self, a: str, b: str):
        self.a, self.b = a, b
        self.line = QLineF()
        self.one_way = False

    def place(self, line: QLineF, one_way: bool) -> None:
        self.line, self.one_way = QLineF(line), one_way

    def arrow(self) -> QPolygonF:
        mid, ang = self.line.pointAt(0.5), math.atan2(self.line.dy(), self.line.dx())
        return QPolygonF([mid + QPointF(8 * math.cos(ang + d), 8 * math.sin(ang + d))
                          for d in (0.0, 2.5, -2.5)])


LINK_COLOUR = QColor(150, 160, 175)


class LinkLayer:
    """Every link as two path items, the lines and the arrowheads: hundreds of items cost
    a paint each (some 10–20 µs apiece here) whenever the view pans or zooms, one path
    does not. Their shapes are the links' strokes and arrowheads, where a line item's
    was: a right-click on a link is not one on an empty cell."""

    def __init__(self, scene: QGraphicsScene):
        self.lines = QGraphicsPathItem()
        self.lines.setPen(QPen(LINK_COLOUR, 2.5, Qt.SolidLine, Qt.RoundCap))
        self.arrows = QGraphicsPathItem()
        self.arrows.setPen(Qt.NoPen)
        self.arrows.setBrush(LINK_COLOUR)
        for item in (self.lines, self.arrows):
            item.setZValue(1)
            scene.addItem(item)

    def draw(self, links) -> None:
        lines, arrows = QPainterPath(), QPainterPath()
        for link in links:
            lines.moveTo(link.line.p1())
            lines.lineTo(link.line.p2())
            if link.one_way:
                arrows.addPolygon(link.arrow())
                arrows.closeSubpath()
        self.lines.setPath(lines)
        self.arrows.setPath(arrows)


class GhostCell(QGraphicsObject):
    """A '+' in an empty cell next to the selected scene: click to spawn there."""

    def __init__(self, grid: "GridView", parent_id: str, cell: tuple[int, int]):
        super().__init__()
        self.grid, self.parent_id, self.cell = grid, parent_id, cell
        self.setAcceptHoverEvents(True)
        self.setCursor(Qt.PointingHandCursor)
        self._hover = False
        self.setZValue(0)
        self.setToolTip("Click: spawn a neighbour here · right click: more")

    def boundingRect(self):
        return QRectF(-NODE_W / 2, -NODE_H / 2, NODE_W, NODE_H)

    def paint(self, painter, option, widget=None):
        painter.setRenderHint(QPainter.Antialiasing)
        painter.setPen(QPen(ACCENT if self._hover else QColor(100, 105, 115), 1.5, Qt.DashLine))
        painter.setBrush(QColor(64, 156, 255, 40) if self._hover else Qt.NoBrush)
        painter.drawRoundedRect(self.boundingRect(), 8, 8)
        painter.setPen(QPen(ACCENT if self._hover else QColor(130, 135, 145), 3))
        painter.drawLine(QPointF(-12, 0), QPointF(12, 0))
        painter.drawLine(QPointF(0, -12), QPointF(0, 12))

    def hoverEnterEvent(self, e):
        self._hover = True
        self.update()

    def hoverLeaveEvent(self, e):
        self._hover = False
        self.update()

    def mousePressEvent(self, e):
        e.accept()

    def mouseReleaseEvent(self, e):
        # A left click spawns; the right button opens the menu (contextMenuEvent) instead.
        parent = self.grid.world.scenes.get(self.parent_id)
        if e.button() == Qt.LeftButton and parent is not None and parent.cell is not None:
            self.grid.request_spawn_at(self.parent_id, self.cell)

    def contextMenuEvent(self, e):
        if self.parent_id in self.grid.world.scenes:
            self.grid.show_menu(ghost_menu(self.grid, self.parent_id, self.cell), e.screenPos())


class GridMinimap(QWidget):
    """An overview of the whole grid in the corner: scenes, links, the visible area.

    Click or drag in it to move the view there. Drawn from node positions only (no
    thumbnails), so it stays cheap for large worlds.
    """

    SIZE = 150

    def __init__(self, grid: "GridView"):
        super().__init__(grid)
        self.grid = grid
        self.setFixedSize(self.SIZE, self.SIZE)
        self.setCursor(Qt.PointingHandCursor)
        self.setToolTip("Overview: click or drag to move the view")
        self._cached: tuple | None = None  # (key, picture): _picture

    def _frame(self):
        # The world alone, not the view: the picture then stays as it is while the view
        # pans and zooms (the view's frame is clipped at the edge).
        rect = self.grid.content_rect().adjusted(-CELL / 2, -CELL / 2, CELL / 2, CELL / 2)
        scale = min((self.width() - 8) / max(rect.width(), 1), (self.height() - 8) / max(rect.height(), 1))
        ox = (self.width() - rect.width() * scale) / 2 - rect.left() * scale
        oy = (self.height() - rect.height() * scale) / 2 - rect.top() * scale
        return scale, ox, oy

    def paintEvent(self, event):
        scale, ox, oy = self._frame()
        p = QPainter(self)
        p.drawPixmap(0, 0, self._picture(scale, ox, oy))
        p.setClipRect(self.rect().adjusted(2, 2, -2, -2))
        view = self.grid.mapToScene(self.grid.viewport().rect()).boundingRect()
        p.setRenderHint(QPainter.Antialiasing)
        p.setBrush(Qt.NoBrush)
        p.setPen(QPen(QColor(255, 255, 255, 200), 1.5))
        p.drawRect(QRectF(QPointF(view.left() * scale + ox, view.top() * scale + oy),
                          QPointF(view.right() * scale + ox, view.bottom() * scale + oy)))

    def _picture(self, scale: float, ox: float, oy: float) -> QPixmap:
        """The world's scenes and links at this frame, drawn again only when they or the
        frame change: the minimap is repainted with every frame of a pan below it."""
        key = (round(scale, 9), round(ox, 2), round(oy, 2), self.grid.content_version,
               self.grid.current(), self.grid.world.start)
        if self._cached is None or self._cached[0] != key:
            self._cached = (key, self._draw(scale, ox, oy))
        return self._cached[1]

    def _draw(self, scale: float, ox: float, oy: float) -> QPixmap:
        pixmap = QPixmap(self.size())
        pixmap.fill(Qt.transparent)
        p = QPainter(pixmap)
        p.setRenderHint(QPainter.Antialiasing)
        p.setBrush(QColor(12, 13, 16, 210))
        p.setPen(QPen(QColor(90, 95, 105), 1))
        p.drawRoundedRect(QRectF(self.rect()).adjusted(0.5, 0.5, -0.5, -0.5), 6, 6)

        def at(pt: QPointF) -> QPointF:
            return QPointF(pt.x() * scale + ox, pt.y() * scale + oy)

        p.setPen(QPen(QColor(130, 135, 145), 1))
        for item in self.grid.links.values():
            p.drawLine(at(item.line.p1()), at(item.line.p2()))
        current = self.grid.current()
        start = self.grid.world.start
        r = max(1.5, min(5.0, NODE_W * scale / 2))
        p.setPen(Qt.NoPen)
        for sid, node in self.grid.nodes.items():
            p.setBrush(ACCENT if sid == current else START if sid == start else QColor(210, 210, 210))
            p.drawEllipse(at(node.pos()), r, r)
        p.end()
        return pixmap

    def _jump(self, pos) -> None:
        scale, ox, oy = self._frame()
        self.grid.centerOn(QPointF((pos.x() - ox) / scale, (pos.y() - oy) / scale))
        self.update()

    def mousePressEvent(self, event):
        self._jump(event.position())

    def mouseMoveEvent(self, event):
        if event.buttons() & Qt.LeftButton:
            self._jump(event.position())


class GridView(QGraphicsView):
    currentChanged = Signal(str)               # scene id ("" for none)
    activated = Signal(str)                    # double click: look at / walk to
    spawnRequested = Signal(str, float, float, object)  # parent, yaw, step factor, cell|None
    moveRequested = Signal(str, object)        # scene id, cell
    connectRequested = Signal(str, str)
    disconnectRequested = Signal(str, str)
    deleteRequested = Signal(str)
    renameRequested = Signal(str)
    startRequested = Signal(str)
    importRequested = Signal(list, object)     # file paths, cell
    addHereRequested = Signal(object)          # an empty cell: add a known panorama there
    hintChanged = Signal(str)                  # what a held key would do ("" for nothing)

    def __init__(self, bridge: WorldBridge, parent=None):
        super().__init__(parent)
        self.setScene(QGraphicsScene(self))
        self.setRenderHints(QPainter.Antialiasing | QPainter.SmoothPixmapTransform)
        self.setBackgroundBrush(QColor(26, 28, 33))
        self.setDragMode(QGraphicsView.ScrollHandDrag)
        self.setTransformationAnchor(QGraphicsView.AnchorUnderMouse)
        self.setViewportUpdateMode(QGraphicsView.SmartViewportUpdate)
        self.setAcceptDrops(True)
        self.setFocusPolicy(Qt.StrongFocus)
        self.nodes: dict[str, SceneNode] = {}
        self.links: dict[frozenset, LinkItem] = {}
        self.placeholders: dict = {}   # by job id; a grow's by (job id, cell)
        self.ghosts: list[GhostCell] = []
        self._content: QRectF | None = None  # content_rect, until the layout changes
        self.content_version = 0
        self._low_detail = False  # zoomed out: cards cached as thumbnails (_refresh_detail)
        self._rubber: QGraphicsLineItem | None = None
        self._bridge: WorldBridge | None = None
        self.aim = OffGridAim(self, CELL)
        self._alt_clicked = False  # the release of an Alt+click keeps the selection
        # The world distance of one cell (the window gives the spawn controller's).
        self.cell_step = lambda: grid_step(self.world)
        self.viewport().setMouseTracking(True)  # the Alt aim follows the mouse
        self.set_bridge(bridge)
        self.scene().selectionChanged.connect(self._on_selection)
        self.minimap = GridMinimap(self)
        self.scene().changed.connect(self._scene_content_changed)
        self.horizontalScrollBar().valueChanged.connect(self._refresh_minimap)
        self.verticalScrollBar().valueChanged.connect(self._refresh_minimap)

    def _scene_content_changed(self, *_):
        self._invalidate_content()  # a card moved, came or went (a pan or zoom changes nothing)
        self._refresh_minimap()

    def _refresh_minimap(self, *_):
        """Shown only when part of the world is out of view."""
        view = self.mapToScene(self.viewport().rect()).boundingRect()
        items = self.content_rect()
        self.minimap.setVisible(bool(self.nodes) and not view.contains(items))
        self.minimap.update()

    def resizeEvent(self, event):
        super().resizeEvent(event)
        m = self.minimap
        m.move(self.viewport().width() - m.width() - 8, self.viewport().height() - m.height() - 8)
        self._refresh_minimap()

    # -- model mirroring ---------------------------------------------------------------------
    @property
    def world(self):
        return self._bridge.world

    def set_bridge(self, bridge: WorldBridge) -> None:
        if self._bridge is not None:
            for sig, slot in self._connections():
                sig.disconnect(slot)
        self._bridge = bridge
        self.aim.forget()
        self.scene().clear()
        self.link_layer = LinkLayer(self.scene())
        self.nodes, self.links, self.placeholders, self.ghosts = {}, {}, {}, []
        self._invalidate_content()
        self._rubber = None
        for sig, slot in self._connections():
            sig.connect(slot)
        for sid in bridge.world.scenes:
            self._add_node(sid, layout=False)
        self._layout()
        for a, b in bridge.world.links:
            self._sync_link(a, b, draw=False)
        self.link_layer.draw(self.links.values())
        self._refresh_scene_rect()

    def _connections(self):
        b = self._bridge
        return [(b.sceneAdded, self._add_node), (b.sceneRemoved, self._remove_node),
                (b.sceneChanged, self._scene_changed), (b.linkAdded, self._sync_link),
                (b.linkRemoved, self._sync_link), (b.worldChanged, self._world_changed)]

    def scene_pos(self, scene: Scene) -> QPointF:
        """Where a scene belongs: its cell, or (off-grid) its world position in cells; the
        card may be nudged from there so that it covers no other (`_layout`)."""
        if scene.cell is not None:
            return cell_to_pos(scene.cell)
        step = grid_step(self.world)
        return QPointF(scene.position[1] / step * CELL, -scene.position[0] / step * CELL)

    def _layout(self) -> None:
        """Place every card: on-grid ones (and placeholders for a cell) in their cell, then
        each off-grid one at the free spot nearest where it belongs, scenes in id order, then
        placeholders in job order, so the same world always looks the same."""
        self._invalidate_content()
        taken, moved, floating = [], set(), []
        for sid, node in sorted(self.nodes.items()):
            scene = self.world.scenes[sid]
            if scene.cell is None:
                floating.append((node, lambda scene=scene: self.scene_pos(scene)))
            else:
                taken.append(cell_to_pos(scene.cell))
                moved |= self._place(node, taken[-1])
        for _, node in sorted(self.placeholders.items(), key=placeholder_order):
            if node.pending.cell is None:
                # Relative to its parent's card, which is placed by now.
                floating.append((node, lambda node=node: self._pending_pos(node.pending)))
            else:
                taken.append(cell_to_pos(node.pending.cell))
                self._place(node, taken[-1])
        for node, ideal in floating:
            taken.append(free_spot(ideal(), taken))
            moved |= self._place(node, taken[-1])
        for key, item in self.links.items():
            if key & moved:
                self._place_link(item)
        self.link_layer.draw(self.links.values())

    @staticmethod
    def _place(node: SceneNode, pos: QPointF) -> set[str]:
        """Move `node` to `pos`; the scene id if it moved (its links follow), else nothing."""
        if node.pos() == pos or node.pressed:
            return set()
        node.setPos(pos)
        return {node.scene_id} if node.scene_id else set()

    def _pending_pos(self, pending: Pending) -> QPointF:
        parent = self.nodes.get(pending.parent)
        if parent is None:
            return QPointF()
        a = math.radians(pending.yaw)
        return parent.pos() + QPointF(math.sin(a), -math.cos(a)) * CELL * pending.step_factor

    def _add_node(self, sid: str, layout: bool = True) -> None:
        node = SceneNode(self, sid)
        self._set_detail(node)
        self.scene().addItem(node)
        self.nodes[sid] = node
        if layout:
            self._layout()
            self._refresh_scene_rect()

    def _remove_node(self, sid: str) -> None:
        node = self.nodes.pop(sid, None)
        if node is not None:
            self.scene().removeItem(node)
        self._layout()
        self._update_ghosts()

    def _scene_changed(self, sid: str, field: str) -> None:
        node = self.nodes.get(sid)
        if node is None:
            return
        if field in ("cell", "position"):
            self._layout()
            self._update_ghosts()
        if field in ("thumbnail", "panorama"):
            node.invalidate()
        node.update()

    def _world_changed(self, field: str) -> None:
        if field == "grid_spacing":
            self._layout()  # off-grid cards stand at their distance in cells
        if field == "start":
            for n in self.nodes.values():
                n.update()

    def _sync_link(self, a: str, b: str, draw: bool = True) -> None:
        key = frozenset((a, b))
        ab, ba = (a, b) in self.world.links, (b, a) in self.world.links
        if not ab and not ba:
            self.links.pop(key, None)
        else:
            item = self.links.setdefault(key, LinkItem(a, b))
            item.a, item.b = (a, b) if ab else (b, a)
            self._place_link(item, one_way=not (ab and ba))
        if draw:
            self.link_layer.draw(self.links.values())

    def _place_link(self, item: LinkItem, one_way: bool | None = None) -> None:
        na, nb = self.nodes.get(item.a), self.nodes.get(item.b)
        if na is not None and nb is not None:
            item.place(QLineF(na.pos(), nb.pos()), item.one_way if one_way is None else one_way)

    def _invalidate_content(self) -> None:
        self._content = None
        self.content_version += 1  # the minimap redraws its picture of the world

    def content_rect(self) -> QRectF:
        """What the cards, placeholders and "+" cells cover, from their centres (the
        scene's itemsBoundingRect would ask every item's Python boundingRect, each time
        the view moves); kept until the layout changes."""
        if self._content is None:
            self._content = covering_rect(
                [*self.nodes.values(), *self.placeholders.values(), *self.ghosts],
                NODE_W + 8, NODE_H + 8)
        return self._content

    def _refresh_scene_rect(self) -> None:
        rect = self.content_rect().adjusted(-2 * CELL, -2 * CELL, 2 * CELL, 2 * CELL)
        self.setSceneRect(rect)

    # -- selection and ghosts -------------------------------------------------------------
    def current(self) -> str | None:
        sel = [i for i in self.scene().selectedItems() if isinstance(i, SceneNode) and i.scene_id]
        return sel[0].scene_id if sel else None

    def select(self, sid: str | None, center: bool = False) -> None:
        self.scene().clearSelection()
        node = self.nodes.get(sid) if sid else None
        if node is not None:
            node.setSelected(True)
            if center:
                self.centerOn(node)

    def _on_selection(self) -> None:
        self._update_ghosts()
        self.currentChanged.emit(self.current() or "")

    def _update_ghosts(self) -> None:
        self._invalidate_content()
        for g in self.ghosts:
            self.scene().removeItem(g)
        self.ghosts = []
        sid = self.current()
        scene = self.world.scenes.get(sid) if sid else None
        if scene is None or scene.cell is None:
            return
        taken = {s.cell for s in self.world.scenes.values()}
        taken |= {p.pending.cell for p in self.placeholders.values()}
        for dc, dr in CARDINALS.values():
            cell = (scene.cell[0] + dc, scene.cell[1] + dr)
            if cell not in taken:
                g = GhostCell(self, sid, cell)
                g.setPos(cell_to_pos(cell))
                self.scene().addItem(g)
                self.ghosts.append(g)

    # -- requests ----------------------------------------------------------------------------
    def request_spawn_at(self, parent_id: str, cell: tuple[int, int]) -> None:
        parent = self.world.scene(parent_id)
        dc, dr = cell[0] - parent.cell[0], cell[1] - parent.cell[1]
        self.spawnRequested.emit(parent_id, yaw_of_cell_offset(dc, dr), math.hypot(dc, dr),
                                 tuple(cell))

    def node_dropped(self, node: SceneNode) -> None:
        cell = pos_to_cell(node.pos())
        scene = self.world.scenes[node.scene_id]
        if self.world.scene_at(cell) is None and cell != scene.cell:
            self.moveRequested.emit(node.scene_id, cell)
        self._layout()  # the model decided: the card goes where it now belongs

    def begin_rubber(self, node: SceneNode) -> None:
        self._rubber = QGraphicsLineItem(QLineF(node.pos(), node.pos()))
        self._rubber.setPen(QPen(ACCENT, 2, Qt.DashLine))
        self._rubber.setZValue(5)
        self.scene().addItem(self._rubber)

    def move_rubber(self, pos: QPointF) -> None:
        if self._rubber is not None:
            line = self._rubber.line()
            self._rubber.setLine(QLineF(line.p1(), pos))

    def end_rubber(self, node: SceneNode, pos: QPointF, mode: str) -> None:
        if self._rubber is not None:
            self.scene().removeItem(self._rubber)
            self._rubber = None
        target = self._node_at(pos)
        if mode == "connect" and target is not None and target.scene_id != node.scene_id:
            self.connectRequested.emit(node.scene_id, target.scene_id)
        elif mode == "spawn" and target is None:
            cell = pos_to_cell(pos)
            parent = self.world.scenes[node.scene_id]
            if parent.cell is not None and self.world.scene_at(cell) is None \
                    and cell != parent.cell:
                self.request_spawn_at(node.scene_id, cell)

    def _node_at(self, pos: QPointF) -> SceneNode | None:
        for item in self.scene().items(pos):
            if isinstance(item, SceneNode) and item.scene_id:
                return item
        return None

    # -- placeholders for running jobs ------------------------------------------------------
    def watch_jobs(self, jobs) -> None:
        """Show a placeholder for every job that carries a `pending=Pending(...)`."""
        watch_jobs(self, jobs)

    def add_placeholder(self, job_id, pending: Pending) -> None:
        node = SceneNode(self, None, pending.title)
        node.pending = pending
        self.scene().addItem(node)
        self.placeholders[job_id] = node
        self._layout()
        self._update_ghosts()

    def set_placeholder_progress(self, job_id: int, fraction: float) -> None:
        node = self.placeholders.get(job_id)
        if node is not None:
            node.progress = fraction
            node.update()

    def remove_placeholder(self, job_id) -> None:
        node = self.placeholders.pop(job_id, None)
        if node is not None:
            self.scene().removeItem(node)
            self._layout()
        self._update_ghosts()

    # -- navigation --------------------------------------------------------------------------
    def fit_all(self) -> None:
        rect = self.content_rect().adjusted(-40, -40, 40, 40)
        if rect.isValid():
            self.fitInView(rect, Qt.KeepAspectRatio)
            if self.transform().m11() > 1.5:
                self.resetTransform()
                self.centerOn(rect.center())
        self._refresh_detail()
        self._refresh_minimap()

    def zoom(self, factor: float) -> None:
        scale = self.transform().m11() * factor
        if 0.05 <= scale <= 4.0:
            self.scale(factor, factor)
            self._refresh_detail()
            self._refresh_minimap()

    def _refresh_detail(self) -> None:
        """Zoomed out past THUMBNAIL_ONLY, every card keeps a small picture of itself, blitted
        unfiltered (alike at that size, several times cheaper), not painted in Python again
        as a large world zooms and pans; zoomed in, cards paint themselves (titles sharp)."""
        low = self.transform().m11() < THUMBNAIL_ONLY
        if low != self._low_detail:
            self._low_detail = low
            self.setRenderHint(QPainter.SmoothPixmapTransform, not low)
            for node in self.nodes.values():
                self._set_detail(node)

    def _set_detail(self, node: SceneNode) -> None:
        cache_as_thumbnail(node, self._low_detail)

    def wheelEvent(self, event):
        self.zoom(1.0015 ** event.angleDelta().y())

    def mousePressEvent(self, event):
        at = event.position().toPoint()
        if event.button() == Qt.LeftButton and event.modifiers() & Qt.AltModifier:
            target = self.aim.target(at)
            if target is not None:
                self._alt_clicked = True  # the selection stays: the spawn is from it
                self.aim.hide()
                self.spawnRequested.emit(*target, None)
                return
        super().mousePressEvent(event)

    def mouseReleaseEvent(self, event):
        if self._alt_clicked:
            self._alt_clicked = False
            return
        super().mouseReleaseEvent(event)

    def mouseMoveEvent(self, event):
        self.aim.follow(event.position().toPoint(), event.modifiers())
        super().mouseMoveEvent(event)

    def keyReleaseEvent(self, event):
        if event.key() == Qt.Key_Alt:
            self.aim.hide()
        super().keyReleaseEvent(event)

    def leaveEvent(self, event):
        self.aim.hide()
        super().leaveEvent(event)

    def keyPressEvent(self, event):
        sid = self.current()
        key = event.key()
        if key == Qt.Key_Alt:
            self.aim.follow(self.viewport().mapFromGlobal(QCursor.pos()), Qt.AltModifier)
        elif key in (Qt.Key_Delete, Qt.Key_Backspace) and sid:
            self.deleteRequested.emit(sid)
        elif key == Qt.Key_F2 and sid:
            self.renameRequested.emit(sid)
        elif key == Qt.Key_F:
            self.fit_all()
        elif key == Qt.Key_Home and self.world.start:
            self.select(self.world.start, center=True)
        elif key in (Qt.Key_Left, Qt.Key_Right, Qt.Key_Up, Qt.Key_Down) and sid:
            self._step_selection(sid, {Qt.Key_Left: (-1, 0), Qt.Key_Right: (1, 0),
                                       Qt.Key_Up: (0, -1), Qt.Key_Down: (0, 1)}[key])
        elif key in (Qt.Key_Plus, Qt.Key_Equal):
            self.zoom(1.25)
        elif key == Qt.Key_Minus:
            self.zoom(0.8)
        else:
            super().keyPressEvent(event)

    def _step_selection(self, sid: str, delta: tuple[int, int]) -> None:
        """Arrow keys: select the nearest scene in that direction on the grid."""
        best = card_towards(self.nodes, sid, delta)
        if best is not None:
            self.select(best, center=True)

    def contextMenuEvent(self, event):
        item = self.itemAt(event.pos())
        if not isinstance(item, SceneNode) or not item.scene_id:
            cell = pos_to_cell(self.mapToScene(event.pos()))
            if item is None and self.world.scene_at(cell) is None:
                self.show_menu(empty_cell_menu(self, cell), event.globalPos())
                return None
            return super().contextMenuEvent(event)  # a "+" cell opens its own
        self.select(item.scene_id)
        self.show_menu(scene_menu(self, item.scene_id), event.globalPos())

    def show_menu(self, menu, global_pos) -> None:
        menu.exec(global_pos)

    # -- drag and drop of image files --------------------------------------------------------
    def dragEnterEvent(self, event):
        if event.mimeData().hasUrls():
            event.acceptProposedAction()
        else:
            super().dragEnterEvent(event)

    def dragMoveEvent(self, event):
        if event.mimeData().hasUrls():
            event.acceptProposedAction()
        else:
            super().dragMoveEvent(event)

    def dropEvent(self, event):
        urls = [u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()]
        if urls:
            cell = pos_to_cell(self.mapToScene(event.position().toPoint()))
            self.importRequested.emit(urls, cell)
            event.acceptProposedAction()
        else:
            super().dropEvent(event)
