"""What a PanoView paints over its frame, on the CPU's or the GPU's (qt/gpu_view.py):
hotspots on the floor, the compass, the banner and the depth overlay's legend. Functions of
the view (its direction, size, hotspots and hover), drawn with the painter given."""

from __future__ import annotations

import math

import cv2
import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import QColor, QFont, QLinearGradient, QPainter, QPainterPath, QPen


def paint_depth_legend(view, p: QPainter) -> None:
    """The depth overlay's colour scale: near (red) to far (blue), in sphere radii."""
    near, far = view.depth_range
    bar = QRectF(12, view.height() - 44, 200, 12)
    gradient = QLinearGradient(bar.topLeft(), bar.topRight())
    for t in np.linspace(0, 1, 9):
        b, g, r = cv2.applyColorMap(np.array([[int(255 * (1 - t))]], np.uint8),
                                    cv2.COLORMAP_TURBO)[0, 0]
        gradient.setColorAt(float(t), QColor(int(r), int(g), int(b)))
    p.setPen(QPen(QColor(255, 255, 255, 200), 1))
    p.setBrush(gradient)
    p.drawRect(bar)
    p.setPen(QColor(255, 255, 255))
    font = QFont(p.font())
    font.setPointSizeF(8.5)
    p.setFont(font)
    p.drawText(QRectF(bar.left(), bar.top() - 16, 260, 14), Qt.AlignLeft,
               "depth, sphere radii (sky left clear)")
    p.drawText(QRectF(bar.left(), bar.bottom() + 2, bar.width(), 14), Qt.AlignLeft,
               f"{near:.2g}")
    p.drawText(QRectF(bar.left(), bar.bottom() + 2, bar.width(), 14), Qt.AlignRight,
               f"{far:.2g}")


def paint_banner(view, p: QPainter) -> None:
    """What is shown, when it is not the scene itself ("Preview"), in a box at the top."""
    font = QFont(p.font())
    font.setPointSizeF(10)
    font.setBold(True)
    p.setFont(font)
    width = p.fontMetrics().horizontalAdvance(view.banner) + 24
    box = QRectF((view.width() - width) / 2, 10, width, 26)
    p.setPen(QPen(QColor(255, 255, 255, 220), 1.5))
    p.setBrush(QColor(200, 110, 0, 215))
    p.drawRoundedRect(box, 8, 8)
    p.setPen(QColor(255, 255, 255))
    p.drawText(box, Qt.AlignCenter, view.banner)


def paint_hotspots(view, p: QPainter) -> None:
    """A disc with an arrow and the label for each linked scene, where it stands."""
    font = QFont(p.font())
    font.setPointSizeF(9)
    font.setBold(True)
    p.setFont(font)
    for hs in view.hotspots:
        pt = view.project(hs.yaw, hs.pitch)
        if pt is None:
            continue
        hover = hs.target == view.hovered
        r = 17 if hover else 14
        p.setPen(QPen(QColor(255, 255, 255, 230), 2.5))
        p.setBrush(QColor(64, 156, 255, 220 if hover else 160))
        p.drawEllipse(pt, r, r)
        # An arrow pointing along the direction of the link.
        a = math.radians(hs.yaw - view.yaw) if not view.flat else 0.0
        tip = pt + QPointF(math.sin(a) * r * 0.6, -math.cos(a) * r * 0.6)
        base_l = pt + QPointF(math.sin(a - 2.4) * r * 0.5, -math.cos(a - 2.4) * r * 0.5)
        base_r = pt + QPointF(math.sin(a + 2.4) * r * 0.5, -math.cos(a + 2.4) * r * 0.5)
        p.setBrush(QColor(255, 255, 255))
        p.setPen(Qt.NoPen)
        p.drawPolygon([tip, base_l, base_r])
        label_rect = QRectF(pt.x() - 90, pt.y() + r + 3, 180, 20)
        p.setPen(QColor(0, 0, 0, 160))
        p.drawText(label_rect.translated(1, 1), Qt.AlignHCenter | Qt.AlignTop, hs.label)
        p.setPen(QColor(255, 255, 255))
        p.drawText(label_rect, Qt.AlignHCenter | Qt.AlignTop, hs.label)


def paint_compass(view, p: QPainter) -> None:
    """North and the field of view, top right."""
    c = QPointF(view.width() - 38, 38)
    p.setPen(QPen(QColor(255, 255, 255, 180), 1.5))
    p.setBrush(QColor(0, 0, 0, 110))
    p.drawEllipse(c, 26, 26)
    # The field of view as a wedge, the view direction up; north where it is.
    path = QPainterPath(c)
    path.arcTo(QRectF(c.x() - 24, c.y() - 24, 48, 48), 90 - view.hfov / 2, view.hfov)
    path.closeSubpath()
    p.setBrush(QColor(64, 156, 255, 110))
    p.setPen(Qt.NoPen)
    p.drawPath(path)
    a = math.radians(-view.yaw)
    n = c + QPointF(math.sin(a) * 20, -math.cos(a) * 20)
    p.setPen(QPen(QColor(255, 80, 80), 2.5))
    p.drawLine(c, n)
    p.setPen(QColor(255, 255, 255))
    p.drawText(QRectF(n.x() - 8, n.y() - 9, 16, 18), Qt.AlignCenter, "N")
