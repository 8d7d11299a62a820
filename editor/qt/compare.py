"""Compare mode: a spawned scene's distorted panorama against its restoration.

Side by side in two synchronized 360° views (look around in one, the other
follows), or in one view with a wipe slider, or flipping between the two; the
stretch map can be overlaid in every mode. A fused scene also shows its source map: which
source each pixel of the distorted panorama came from, each in its colour, the seams
between them drawn white.

A pair wider than PREVIEW_WIDTH opens at once at that width and is refined to full
resolution in a job: the pyramids and stretch overlay of a 6144×3072 pair take a second
or more, too long to hold the GUI thread (benchmarks/bench_compare.py).
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QPainter, QPen, QColor
from PySide6.QtWidgets import (QButtonGroup, QCheckBox, QDialog, QHBoxLayout, QLabel,
                               QPushButton, QRadioButton, QSlider, QStackedWidget, QVBoxLayout,
                               QWidget)

from ..world.images import fit_width
from .jobs import Job, JobManager, JobState
from ..pano_view import Levels, PanoView, _pyramid, grid_overlay, image_pyramid, stretch_overlay
from ..restoration.restore import check_cancel

PREVIEW_WIDTH = 2048
SOURCE_MAP_WIDTH = 1024
# BGR, distinct on the plaza's sand and sky: the parent blue, then orange, green, magenta…
SOURCE_COLOURS = np.array([(0, 0, 0), (230, 140, 40), (40, 140, 240), (60, 200, 80),
                           (200, 60, 200), (40, 220, 230), (160, 160, 160), (90, 90, 230)],
                          np.uint8)


def source_map_picture(distorted: np.ndarray, source_map: np.ndarray,
                       width: int = SOURCE_MAP_WIDTH) -> np.ndarray:
    """The distorted panorama tinted by the source each pixel came from (SOURCE_COLOURS[k]
    for source k; what none saw stays as it is), the seams between sources white."""
    import cv2
    h = width // 2
    image = cv2.resize(distorted, (width, h), interpolation=cv2.INTER_AREA)
    labels = cv2.resize(source_map, (width, h), interpolation=cv2.INTER_NEAREST)
    tint = SOURCE_COLOURS[np.minimum(labels, len(SOURCE_COLOURS) - 1)]
    out = np.where(labels[..., None] > 0, image // 2 + tint // 2, image).astype(np.uint8)
    seam = np.zeros(labels.shape, bool)
    seam[:, 1:] |= (labels[:, 1:] != labels[:, :-1]) & (labels[:, 1:] > 0) & (labels[:, :-1] > 0)
    seam[1:] |= (labels[1:] != labels[:-1]) & (labels[1:] > 0) & (labels[:-1] > 0)
    out[seam] = 255
    return out


def compare_levels(distorted: np.ndarray, restored: np.ndarray, stretch: np.ndarray | None,
                   max_width: int | None = None, cancel=None) -> tuple[Levels, Levels]:
    """The pyramids of the distorted and the restored views, at most `max_width` wide; they
    share one stretch overlay and grid (the costliest part, and the same for both)."""
    distorted, restored = fit_width(distorted, max_width), fit_width(restored, max_width)
    overlay = _pyramid(stretch_overlay(fit_width(stretch, max_width))) \
        if stretch is not None else []
    check_cancel(cancel)
    grid = _pyramid(grid_overlay(distorted.shape[0]))
    first = Levels(image_pyramid(distorted), overlay, grid)
    check_cancel(cancel)
    return first, Levels(image_pyramid(restored), overlay, grid)


class WipeView(PanoView):
    """One view of two panoramas: `first` left of the wipe line, `second` right of it."""

    USES_GPU = False  # its frames are two renders cut together, on the CPU

    def __init__(self, parent=None):
        super().__init__(parent)
        self.split = 0.5
        self._second: list[np.ndarray] = []
        self.flip_mode = False
        self.showing_second = False

    def set_pair(self, first: Levels | None, second: Levels | None):
        self._second = second.image if second is not None else []
        self.set_levels(first)

    def _render(self, shared: bool, size=None):
        frame = super()._render(shared, size)
        if frame is None or not self._second:
            return frame
        first = self._levels
        self._levels = self._second
        try:
            other = super()._render(shared, size)
        finally:
            self._levels = first
        if self.flip_mode:
            return other if self.showing_second else frame
        cut = int(round(self.split * frame.shape[1]))
        out = frame.copy()
        out[:, cut:] = other[:, cut:]
        return out

    def paintEvent(self, event):
        super().paintEvent(event)
        if self.flip_mode or not self._second:
            return
        p = QPainter(self)
        x = self.split * self.width()
        p.setPen(QPen(QColor(255, 255, 255, 220), 2))
        p.drawLine(int(x), 0, int(x), self.height())
        # Labels at the bottom, clear of the compass in the top-right corner.
        p.drawText(8, self.height() - 10, "distorted")
        p.drawText(self.width() - 70, self.height() - 10, "restored")

    def set_split(self, fraction: float):
        self.split = min(max(fraction, 0.0), 1.0)
        self._frame_key = None
        self.update()


class CompareDialog(QDialog):
    def __init__(self, title: str, distorted: np.ndarray, restored: np.ndarray,
                 stretch: np.ndarray | None, start_view=(0.0, 0.0, 90.0), parent=None,
                 jobs: JobManager | None = None, source_map: np.ndarray | None = None,
                 source_names: tuple[str, ...] = ()):
        """`jobs` refines a pair wider than PREVIEW_WIDTH; without it, all is built here.
        `source_map` (a fused scene's) with the names of its sources is shown on request."""
        super().__init__(parent)
        self.setWindowTitle(f"Compare — {title}")
        self.resize(1200, 560)
        layout = QVBoxLayout(self)
        bar = QHBoxLayout()
        self.modes = QButtonGroup(self)
        for i, name in enumerate(("Side by side", "Wipe", "Flip")):
            b = QRadioButton(name)
            self.modes.addButton(b, i)
            bar.addWidget(b)
        self.modes.button(0).setChecked(True)
        self.stretch_box = QCheckBox("Stretch map")
        self.stretch_box.setEnabled(stretch is not None)
        self.stretch_box.setToolTip("Red: magnified (detail was missing), blue: squeezed")
        bar.addWidget(self.stretch_box)
        self.sources_box = QCheckBox("Source map")
        self.sources_box.setEnabled(source_map is not None)
        self.sources_box.setToolTip("Which scene each pixel of the distorted panorama came "
                                    "from (fused scenes), seams in white" if source_map is
                                    not None else "Only a scene fused from several has one")
        bar.addWidget(self.sources_box)
        self.flip_button = QPushButton("Flip")
        self.flip_button.setShortcut("F")
        bar.addWidget(self.flip_button)
        self.slider = QSlider(Qt.Horizontal)
        self.slider.setRange(0, 1000)
        self.slider.setValue(500)
        bar.addWidget(QLabel("Wipe"))
        bar.addWidget(self.slider, 1)
        self.note = QLabel()  # says while what is shown is not yet the full resolution
        self.note.setStyleSheet("color: #e0a030")
        bar.addWidget(self.note)
        layout.addLayout(bar)

        self.stack = QStackedWidget()
        pair = QWidget()
        row = QHBoxLayout(pair)
        row.setContentsMargins(0, 0, 0, 0)
        self.left, self.right = PanoView(), PanoView()
        for view, label in ((self.left, "Distorted (warp)"), (self.right, "Restored")):
            col = QVBoxLayout()
            col.addWidget(QLabel(label))
            col.addWidget(view, 1)
            view.set_view(*start_view, emit=False)
            row.addLayout(col)
        self.wipe = WipeView()
        self.wipe.set_view(*start_view, emit=False)
        self.stack.addWidget(pair)
        self.stack.addWidget(self.wipe)
        layout.addWidget(self.stack, 1)
        self.source_panel = QLabel()
        self.source_panel.setAlignment(Qt.AlignCenter)
        self.source_panel.hide()
        layout.addWidget(self.source_panel)
        if source_map is not None:
            self._source_picture = source_map_picture(distorted, source_map)
            legend = "   ".join(
                f"<span style='color: rgb({c[2]},{c[1]},{c[0]})'>■</span> {name}"
                for name, c in zip(source_names, SOURCE_COLOURS[1:]))
            self.source_panel.setToolTip(legend)
            self.sources_box.toggled.connect(self._show_sources)
            self.source_legend = QLabel(legend)
            self.source_legend.setTextFormat(Qt.RichText)
            self.source_legend.hide()
            layout.addWidget(self.source_legend)

        # Synchronize: whichever view moves, the others follow without echoing back.
        for src in (self.left, self.right, self.wipe):
            src.viewChanged.connect(lambda y, p, f, src=src: self._sync(src, y, p, f))
        self.modes.idToggled.connect(self._mode)
        self.stretch_box.toggled.connect(
            lambda on: [v.set_overlays(stretch=on) for v in (self.left, self.right, self.wipe)])
        self.slider.valueChanged.connect(lambda v: self.wipe.set_split(v / 1000))
        self.flip_button.clicked.connect(self.flip)
        self._mode(0, True)

        self.jobs = jobs
        self.refining: Job | None = None
        refine = jobs is not None and max(distorted.shape[1], restored.shape[1]) > PREVIEW_WIDTH
        self._show_levels(*compare_levels(distorted, restored, stretch,
                                          max_width=PREVIEW_WIDTH if refine else None))
        if refine:
            small = self.left.panorama.shape
            self.note.setText(f"Showing {small[1]}×{small[0]}, refining to "
                              f"{distorted.shape[1]}×{distorted.shape[0]}…")
            jobs.jobEnded.connect(self._refine_ended)
            self.refining = jobs.submit(
                f"Compare {title} at full resolution",
                lambda progress, cancel: compare_levels(distorted, restored, stretch,
                                                        cancel=cancel), kind="compare")
        self.finished.connect(self._closing)

    def _show_sources(self, on: bool) -> None:
        from PySide6.QtGui import QImage, QPixmap
        if on and self.source_panel.pixmap().isNull():
            rgb = np.ascontiguousarray(self._source_picture[:, :, ::-1])
            h, w = rgb.shape[:2]
            self.source_panel.setPixmap(QPixmap.fromImage(
                QImage(rgb.data, w, h, 3 * w, QImage.Format_RGB888).copy()).scaledToWidth(
                    min(w, 900), Qt.SmoothTransformation))
        self.source_panel.setVisible(on)
        self.source_legend.setVisible(on)

    def _show_levels(self, distorted: Levels | None, restored: Levels | None) -> None:
        self.left.set_levels(distorted)
        self.right.set_levels(restored)
        self.wipe.set_pair(distorted, restored)

    def _refine_ended(self, job_id: int) -> None:
        job = self.refining
        if job is None or job.id != job_id:
            return
        self.refining = None
        self.jobs.jobEnded.disconnect(self._refine_ended)
        self.jobs.clear_ended()  # the manager keeps no copy of the levels
        if job.state == JobState.FINISHED and not job.cancel_event.is_set():  # still open
            self._show_levels(*job.result)
            self.note.clear()
        elif job.state == JobState.FAILED:
            self.note.setText(f"Full resolution failed: {job.error}")

    def _closing(self) -> None:
        """Stop refining (its result is dropped when it ends) and let the pixels go now, not
        when the window that owns this dialog does."""
        if self.refining is not None:
            self.jobs.cancel(self.refining.id)
        self._show_levels(None, None)

    def _sync(self, source, yaw, pitch, fov):
        for v in (self.left, self.right, self.wipe):
            if v is not source:
                v.set_view(yaw, pitch, fov, emit=False)

    def _mode(self, mode_id, checked):
        if not checked:
            return
        self.stack.setCurrentIndex(0 if mode_id == 0 else 1)
        self.wipe.flip_mode = mode_id == 2
        self.wipe._frame_key = None
        self.wipe.update()
        self.slider.setEnabled(mode_id == 1)
        self.flip_button.setEnabled(mode_id == 2)

    def flip(self):
        self.wipe.showing_second = not self.wipe.showing_second
        self.wipe._frame_key = None
        self.wipe.update()
