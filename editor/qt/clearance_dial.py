"""The spawn panel's direction dial, with the free distance around the scene drawn on it:
a shaded outline whose radius in each direction is how far a move may go there (the rim
is the longest step), and a dot where the panel's step would land, red past the outline."""

from __future__ import annotations

import math

from PySide6.QtCore import QPointF, Qt
from PySide6.QtGui import QBrush, QColor, QPainter, QPen, QPolygonF
from PySide6.QtWidgets import QDial

from ..geometry.clearance import Clearance

FREE_COLOUR = QColor(60, 170, 90)
BLOCKED_COLOUR = QColor(220, 60, 50)


class ClearanceDial(QDial):
    """A wrapping QDial (north up, its value the yaw + 180°) that shows a `Clearance`."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setRange(0, 359)
        self.setWrapping(True)
        self.setNotchesVisible(True)
        self.clearance: Clearance | None = None
        self.step = 0.0
        self.longest = 1.0   # the step drawn at the rim

    def show_clearance(self, clearance: Clearance | None, step: float, longest: float) -> None:
        self.clearance, self.step, self.longest = clearance, step, longest
        self.update()

    def _point(self, yaw_deg: float, fraction: float) -> QPointF:
        """Where the needle towards `yaw_deg` is `fraction` of the way to the rim; the
        angle is the one QStyle gives the needle (qstylehelper's calcRadialPos)."""
        value = (yaw_deg + 180.0) % 360.0
        lo, hi = self.minimum(), self.maximum()
        a = 1.5 * math.pi + (hi - value) * 2 * math.pi / (hi - lo)
        r = min(self.width(), self.height()) / 2 - 4
        return QPointF(self.width() / 2 + fraction * r * math.cos(a),
                       self.height() / 2 - fraction * r * math.sin(a))

    def _fraction(self, distance: float) -> float:
        return float(min(distance, self.longest) / self.longest)

    def paintEvent(self, event) -> None:  # noqa: N802 — Qt's name
        super().paintEvent(event)
        if self.clearance is None:
            return
        painter = QPainter(self)
        painter.setRenderHint(QPainter.Antialiasing)
        free = self.clearance.frees
        outline = QPolygonF([self._point(k, self._fraction(free[k])) for k in range(0, 360, 2)])
        fill = QColor(FREE_COLOUR)
        fill.setAlpha(70)
        painter.setPen(QPen(FREE_COLOUR, 1.2))
        painter.setBrush(QBrush(fill))
        painter.drawPolygon(outline)
        yaw = (self.value() - 180) % 360
        beyond = self.step > self.clearance.free(yaw)
        painter.setPen(Qt.NoPen)
        painter.setBrush(BLOCKED_COLOUR if beyond else FREE_COLOUR.darker(130))
        painter.drawEllipse(self._point(yaw, self._fraction(self.step)), 3.5, 3.5)
        painter.end()
