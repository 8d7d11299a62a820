"""The inspector: spawn controls and the selected scene's details.

Widgets only show state and emit requests; the window applies them as undo
commands or jobs.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (QCheckBox, QComboBox, QDoubleSpinBox, QFormLayout,
                               QGroupBox, QHBoxLayout, QLabel, QLineEdit, QPushButton,
                               QSpinBox, QVBoxLayout, QWidget)
from superqt import QLabeledDoubleSlider

from ..geometry.clearance import Clearance
from ..ops.fusion import SOURCE_MODES
from ..world.model import DEFAULT_CAMERA_HEIGHT, Scene, World, cell_towards
from ..world.spacing import TOLERANCE, spacing_in_use
from ..geometry.reprojection import SPAWN_PROXIES
from ..restoration.restore import RestoreSettings, backend_names, settings_used
from .clearance_dial import ClearanceDial


@dataclass(frozen=True)
class SpawnValues:
    """What the spawn panel says, read at once (the spawn controller's only input from it).
    An empty prompt in `settings` stands for the world's prompt."""

    yaw: float
    step: float
    proxy: str
    camera_height: float | None
    settings: RestoreSettings
    preview: bool
    sources: str = "near"   # one of SOURCE_MODES


def is_cardinal(yaw: float) -> bool:
    """North, east, south or west: a direction that leads to a grid cell."""
    return cell_towards((0, 0), yaw) is not None


def _labeled_slider(lo, hi, value, decimals=2):
    s = QLabeledDoubleSlider(Qt.Horizontal)
    s.setRange(lo, hi)
    s.setDecimals(decimals)
    s.setValue(value)
    return s


class SpawnPanel(QGroupBox):
    """Direction, step, proxy and restoration settings for the next spawn."""

    spawnClicked = Signal()
    paramsChanged = Signal()
    previewToggled = Signal(bool)

    def __init__(self, parent=None):
        super().__init__("Spawn a neighbour", parent)
        form = QFormLayout(self)
        self.dial = ClearanceDial()
        self.dial.setFixedSize(84, 84)
        self.yaw_box = QDoubleSpinBox()
        self.yaw_box.setRange(0.0, 359.9)
        self.yaw_box.setWrapping(True)
        self.yaw_box.setDecimals(1)
        self.yaw_box.setSuffix("°")
        self.follow = QCheckBox("where I'm looking")
        self.follow.setChecked(True)
        self.follow.setToolTip("Keep the direction in sync with the panorama view")
        col = QVBoxLayout()
        col.addWidget(self.yaw_box)
        col.addWidget(self.follow)
        row = QHBoxLayout()
        row.addWidget(self.dial)
        row.addLayout(col)
        form.addRow("Direction", row)
        self.step = _labeled_slider(0.05, 0.95, 0.35)
        self.step.setToolTip("Fraction of the sphere radius")
        form.addRow("Step", self.step)
        self.free_note = QLabel()
        self.free_note.setWordWrap(True)
        self.free_note.setToolTip("How far the scene's depth lets a move go in this direction "
                                  "before the camera meets a surface (the dial's green "
                                  "outline, all around)")
        form.addRow("", self.free_note)
        self.clearance: Clearance | None = None   # the selected scene's (set_clearance)
        self._clearance_unknown = ""               # what to say without one
        self.grid_note = QLabel()
        self.grid_note.setWordWrap(True)
        self.grid_note.setStyleSheet("color: gray;")
        form.addRow("", self.grid_note)
        self.grid_spacing: float | None = None  # the world's (set_grid_spacing)
        self._cardinal = False  # the direction leads to a cell
        self.proxy = QComboBox()
        self.proxy.addItems(list(SPAWN_PROXIES))
        self.proxy.setToolTip("auto: the scene's depth when it has one, else the floor; "
                              "sphere: the paper's model; floor: sphere with a flat floor; "
                              "depth: the scene's own depth (holes where the move reveals "
                              "what was hidden)")
        self.height = QDoubleSpinBox()
        self.height.setRange(0.05, 0.95)
        self.height.setSingleStep(0.05)
        self.height.setValue(DEFAULT_CAMERA_HEIGHT)
        self.height.setEnabled(True)  # auto may mean the floor
        prow = QHBoxLayout()
        prow.addWidget(self.proxy)
        prow.addWidget(QLabel("camera height"))
        prow.addWidget(self.height)
        form.addRow("Proxy", prow)
        self.sources = QComboBox()
        self.sources.addItems(list(SOURCE_MODES))
        self.sources.setToolTip("near: the new scene is fused from every scene within two "
                                "steps that saw the place; parent: from this scene alone")
        form.addRow("Sources", self.sources)
        self.backend = QComboBox()
        self.backend.addItems(backend_names())
        self.backend.setToolTip("auto: diffusion if a model folder is configured, else the "
                                "shipped learned model, else classical")
        form.addRow("Restoration", self.backend)
        self.backend_info = QLabel()
        self.backend_info.setWordWrap(True)
        self.backend_info.setStyleSheet("color: gray;")
        form.addRow("", self.backend_info)
        self.backend.currentTextChanged.connect(self._describe_backend)
        self.model = QLineEdit()
        self.model.setPlaceholderText("shipped model (learned) / none")
        self.model.setToolTip("learned: an .onnx file of our or LaMa's contract; diffusion: a "
                              "Stable Diffusion 1.5 ONNX folder")
        self.browse = QPushButton("…")
        self.browse.setFixedWidth(28)
        mrow = QHBoxLayout()
        mrow.addWidget(self.model)
        mrow.addWidget(self.browse)
        form.addRow("Model", mrow)
        self.steps = QSpinBox()
        self.steps.setRange(1, 200)
        self.steps.setValue(20)
        self.steps.setToolTip("diffusion: denoising steps")
        form.addRow("Steps", self.steps)
        self.prompt = QLineEdit()
        self.prompt.setPlaceholderText("the world's prompt")
        form.addRow("Prompt", self.prompt)
        self.strength = _labeled_slider(0.0, 1.0, 0.5)
        form.addRow("Strength", self.strength)
        self.seed = QSpinBox()
        self.seed.setRange(0, 2**31 - 1)
        form.addRow("Seed", self.seed)
        self._form = form
        # The settings each backend reads; the others are hidden (settings_used).
        self._setting_rows = {"model": mrow, "steps": self.steps, "prompt": self.prompt,
                              "strength": self.strength, "seed": self.seed}
        self.dialogs = None  # set by the window: the model browser goes through it
        self.preview = QCheckBox("Live preview of the warp")
        self.preview.setToolTip("Show the distorted panorama in the viewer while you adjust")
        form.addRow(self.preview)
        self.button = QPushButton("Spawn")
        self.button.setDefault(True)
        form.addRow(self.button)

        self.dial.valueChanged.connect(lambda v: self._set_yaw(float(v), from_dial=True))
        self.yaw_box.valueChanged.connect(lambda v: self._set_yaw(v, from_box=True))
        self.proxy.currentTextChanged.connect(
            lambda t: self.height.setEnabled(t in ("floor", "auto")))
        for sig in (self.step.valueChanged, self.proxy.currentTextChanged,
                    self.height.valueChanged):
            sig.connect(lambda *_: self.paramsChanged.emit())
        self.step.valueChanged.connect(lambda *_: self._describe_grid())
        self.step.valueChanged.connect(lambda *_: self._describe_clearance())
        self.preview.toggled.connect(self.previewToggled)
        self.button.clicked.connect(self.spawnClicked)
        self.browse.clicked.connect(self._browse)
        self._describe_backend(self.backend.currentText())
        self._set_yaw(0.0)  # put the dial's needle at north, where the box says we are

    def _set_yaw(self, yaw: float, from_dial=False, from_box=False) -> None:
        yaw %= 360.0
        if not from_dial:
            self.dial.blockSignals(True)
            # QDial's 0 is at the bottom; offset so that north is up.
            self.dial.setValue(int(round(yaw + 180)) % 360)
            self.dial.blockSignals(False)
        else:
            yaw = (yaw - 180) % 360
        if not from_box:
            self.yaw_box.blockSignals(True)
            self.yaw_box.setValue(yaw)
            self.yaw_box.blockSignals(False)
        if from_dial or from_box:
            self.follow.setChecked(False)
        was_cardinal, self._cardinal = self._cardinal, is_cardinal(yaw)
        if self._cardinal and not was_cardinal:
            self._follow_spacing()  # turning onto a grid direction: one cell's step
        self._describe_grid()
        self._describe_clearance()
        self.paramsChanged.emit()

    @property
    def yaw(self) -> float:
        return self.yaw_box.value()

    def set_grid_spacing(self, spacing: float | None) -> None:
        """The world's grid spacing: the step a spawn onto a cell takes."""
        self.grid_spacing = spacing
        if is_cardinal(self.yaw):
            self._follow_spacing()
        self._describe_grid()

    def _follow_spacing(self) -> None:
        if self.grid_spacing is not None:
            self.step.setValue(self.grid_spacing)

    def _describe_grid(self) -> None:
        """Say whether the spawn in the panel's direction and step lands on the grid."""
        spacing = self.grid_spacing
        if not is_cardinal(self.yaw):
            text = "Off-grid: only north, east, south and west lead to a cell"
        elif spacing is None:
            text = "Onto the grid: this step becomes the world's grid spacing"
        elif abs(self.step.value() - spacing) <= TOLERANCE:
            text = f"Onto the grid (spacing {spacing:.2f})"
        else:
            text = f"Off-grid: the grid spacing is {spacing:.2f}"
        self.grid_note.setText(text)

    def set_clearance(self, clearance: Clearance | None, unknown: str = "") -> None:
        """The selected scene's free distances; without them, `unknown` says why (nothing
        said when it is empty)."""
        self.clearance, self._clearance_unknown = clearance, unknown
        self._describe_clearance()

    def _describe_clearance(self) -> None:
        """Say how far a move in the panel's direction may go, and warn when the step goes
        further (the spawn would be refused)."""
        c, step = self.clearance, self.step.value()
        self.dial.show_clearance(c, step, self.step.maximum())
        warn = False
        if c is None:
            text = self._clearance_unknown
        elif math.isinf(c.distance(self.yaw)):
            text = "Free ahead: nothing in the way as far as the depth reaches"
        else:
            free, surface = c.free(self.yaw), c.distance(self.yaw)
            warn = step > free
            text = (f"This step walks into a surface {surface:.2f} ahead: at most {free:.2f} "
                    "is free" if warn else
                    f"Free ahead: {free:.2f} (a surface at {surface:.2f})")
        self.free_note.setText(text)
        self.free_note.setVisible(bool(text))
        self.free_note.setStyleSheet("color: #c0392b;" if warn else "color: gray;")
        self.button.setToolTip("The spawn would be refused: shorten the step or turn"
                               if warn else "")

    def set_yaw(self, yaw: float) -> None:
        self._set_yaw(yaw)

    def follow_view(self, yaw: float) -> None:
        if self.follow.isChecked():
            self._set_yaw(yaw)

    def _describe_backend(self, name: str) -> None:
        """Say what the chosen backend will run on (the execution provider for ONNX), and
        show only the settings it reads."""
        from ..restoration.restore import RestoreError, resolve_backend
        try:
            concrete = resolve_backend(name)
        except RestoreError as exc:
            self.backend_info.setText(str(exc))
            return
        used = settings_used(concrete)
        for key, row in self._setting_rows.items():
            self._form.setRowVisible(row, key in used)
        text = {"classical": "OpenCV guided-filter detail recovery",
                "none": "no restoration: the warp as it is"}.get(concrete, "")
        if concrete in ("learned", "diffusion"):
            try:
                from ..restore_onnx import available_providers
                provider = available_providers()[0].replace("ExecutionProvider", "")
            except ImportError:
                provider = "unavailable (no onnxruntime)"
            text = ("shipped model (or Model below)" if concrete == "learned"
                    else "Stable Diffusion folder in Model") + f" · runs on {provider}"
        self.backend_info.setText(f"{concrete}: {text}" if name == "auto" else text)

    def _browse(self) -> None:
        from .dialogs import MODEL_FILTER
        if self.dialogs is None:
            return
        if self.backend.currentText() == "diffusion":
            path = self.dialogs.folder("Stable Diffusion ONNX folder")
        else:
            path = self.dialogs.open_path("Restoration model", MODEL_FILTER)
        if path:
            self.model.setText(path)

    def settings(self, world: World | None = None) -> RestoreSettings:
        return RestoreSettings(backend=self.backend.currentText(),
                               prompt=self.prompt.text().strip() or (world.prompt if world
                                                                     else ""),
                               strength=round(self.strength.value(), 3), seed=self.seed.value(),
                               steps=self.steps.value(),
                               model=self.model.text().strip() or None)

    def values(self) -> SpawnValues:
        proxy, height = self.proxy_params()
        return SpawnValues(self.yaw, self.step.value(), proxy, height, self.settings(),
                           self.preview.isChecked(), self.sources.currentText())

    def spawn_settings(self) -> dict:
        """What is kept per world (controllers/spawn_memory.py)."""
        return {"step": round(self.step.value(), 3), "proxy": self.proxy.currentText(),
                "backend": self.backend.currentText(), "sources": self.sources.currentText()}

    def apply_spawn_settings(self, settings: dict) -> None:
        """Settings kept for a world; an entry this version does not offer is left alone."""
        step = settings.get("step")
        if isinstance(step, (int, float)) and 0.05 <= step <= 0.95:
            self.step.setValue(float(step))
        for box, key in ((self.proxy, "proxy"), (self.backend, "backend"),
                         (self.sources, "sources")):
            if box.findText(str(settings.get(key))) >= 0:
                box.setCurrentText(str(settings[key]))

    def proxy_params(self) -> tuple[str, float | None]:
        kind = self.proxy.currentText()
        return kind, (round(self.height.value(), 3) if kind in ("floor", "auto") else None)


class WorldPanel(QGroupBox):
    """The world's title, default prompt, default floor camera height and grid spacing."""

    changeRequested = Signal(dict)

    def __init__(self, parent=None):
        super().__init__("World", parent)
        form = QFormLayout(self)
        self.title = QLineEdit()
        self.prompt = QLineEdit()
        self.prompt.setPlaceholderText("used by prompt-driven restoration and new scenes")
        self.height = QDoubleSpinBox()
        self.height.setRange(0.05, 0.95)
        self.height.setSingleStep(0.05)
        self.height.setToolTip("Default camera height above the floor (floor proxy, walking)")
        form.addRow("Title", self.title)
        form.addRow("Prompt", self.prompt)
        form.addRow("Camera height", self.height)
        self.spacing = QDoubleSpinBox()
        self.spacing.setRange(0.0, 0.95)
        self.spacing.setDecimals(3)
        self.spacing.setSingleStep(0.05)
        self.spacing.setSpecialValueText("not set")
        self.spacing.setToolTip("How far apart neighbouring grid cells stand (sphere radii): a "
                                "spawn onto a cell moves this far. The first spawn onto a cell "
                                "sets it")
        form.addRow("Grid spacing", self.spacing)
        self.spacing.editingFinished.connect(self._spacing_edited)
        self.lossless = QCheckBox("Store new panoramas losslessly (PNG)")
        self.lossless.setToolTip("Off: spawned panoramas are kept as JPEG (quality 95), several "
                                 "times smaller; imported panoramas always keep their own file")
        form.addRow(self.lossless)
        self.lossless.toggled.connect(lambda on: self.changeRequested.emit({"lossless": on}))
        self.title.editingFinished.connect(lambda: self._edited("title", self.title))
        self.prompt.editingFinished.connect(lambda: self._edited("prompt", self.prompt))
        self.height.editingFinished.connect(
            lambda: self.changeRequested.emit({"camera_height": round(self.height.value(), 3)}))

    def _spacing_edited(self) -> None:
        value = round(self.spacing.value(), 3)
        if value > 0:
            self.changeRequested.emit({"grid_spacing": value})

    def _edited(self, key, edit):
        if edit.isModified():
            edit.setModified(False)
            self.changeRequested.emit({key: edit.text()})

    def show_world(self, world: World) -> None:
        self.title.setText(world.title)
        self.prompt.setText(world.prompt)
        widgets = (self.height, self.lossless)
        for widget in widgets:
            widget.blockSignals(True)
        self.height.setValue(world.camera_height)
        self.lossless.setChecked(world.lossless)
        for widget in widgets:
            widget.blockSignals(False)
        self.show_spacing(world)

    def show_spacing(self, world: World) -> None:
        self.spacing.blockSignals(True)
        self.spacing.setValue(world.grid_spacing or 0.0)
        self.spacing.blockSignals(False)
        # Once scenes stand a spacing apart, another spacing would make the grid lie.
        self.spacing.setEnabled(not spacing_in_use(world))


class SceneInspector(QGroupBox):
    """Title, prompt, position and lineage of the selected scene."""

    renameRequested = Signal(str, str)
    promptRequested = Signal(str, str)
    compareRequested = Signal(str)
    rerunRequested = Signal(str)
    rehealRequested = Signal(str)
    keepVersionRequested = Signal(str, bool)   # scene, keep the new version?

    def __init__(self, parent=None):
        super().__init__("Scene", parent)
        self.scene_id: str | None = None
        form = QFormLayout(self)
        self.title = QLineEdit()
        form.addRow("Title", self.title)
        self.prompt = QLineEdit()
        form.addRow("Prompt", self.prompt)
        self.where = QLabel()
        form.addRow("Position", self.where)
        self.lineage = QLabel()
        self.lineage.setWordWrap(True)
        self.lineage.setTextInteractionFlags(Qt.TextSelectableByMouse)
        form.addRow("Lineage", self.lineage)
        buttons = QHBoxLayout()
        self.compare = QPushButton("Compare…")
        self.compare.setToolTip("Distorted vs restored, side by side")
        self.rerun = QPushButton("Re-run restoration")
        self.reheal = QPushButton("Re-heal from neighbours")
        self.reheal.setToolTip("Rebuild this scene from every scene around it that saw the "
                               "place, as a new version you can keep or drop")
        buttons.addWidget(self.compare)
        buttons.addWidget(self.rerun)
        form.addRow(buttons)
        form.addRow(self.reheal)
        self.version_row = QWidget()
        vr = QHBoxLayout(self.version_row)
        vr.setContentsMargins(0, 0, 0, 0)
        self.version_label = QLabel("A new version is ready:")
        self.keep_new = QPushButton("Keep new")
        self.keep_old = QPushButton("Keep old")
        vr.addWidget(self.version_label)
        vr.addWidget(self.keep_new)
        vr.addWidget(self.keep_old)
        form.addRow(self.version_row)
        self.version_row.hide()
        self.title.editingFinished.connect(self._title_done)
        self.prompt.editingFinished.connect(self._prompt_done)
        self.compare.clicked.connect(lambda: self.scene_id and self.compareRequested.emit(self.scene_id))
        self.rerun.clicked.connect(lambda: self.scene_id and self.rerunRequested.emit(self.scene_id))
        self.reheal.clicked.connect(
            lambda: self.scene_id and self.rehealRequested.emit(self.scene_id))
        self.keep_new.clicked.connect(lambda: self.keepVersionRequested.emit(self.scene_id, True))
        self.keep_old.clicked.connect(lambda: self.keepVersionRequested.emit(self.scene_id, False))
        self.show_scene(None, None)

    def _title_done(self):
        if self.scene_id and self.title.isModified():
            self.title.setModified(False)
            self.renameRequested.emit(self.scene_id, self.title.text())

    def _prompt_done(self):
        if self.scene_id and self.prompt.isModified():
            self.prompt.setModified(False)
            self.promptRequested.emit(self.scene_id, self.prompt.text())

    def show_scene(self, world: World | None, scene: Scene | None, has_candidate=False) -> None:
        self.scene_id = scene.id if scene else None
        for w in (self.title, self.prompt, self.compare, self.rerun, self.reheal):
            w.setEnabled(scene is not None)
        if scene is None:
            self.title.setText("")
            self.prompt.setText("")
            self.where.setText("—")
            self.lineage.setText("—")
            self.version_row.hide()
            return
        self.title.setText(scene.title)
        self.prompt.setText(scene.prompt)
        cell = f"cell {scene.cell[0]}, {scene.cell[1]}" if scene.cell else "off-grid"
        w, h = scene.size
        self.where.setText(f"({scene.position[0]:+.3f}, {scene.position[1]:+.3f}) · {cell} · "
                           f"{w}×{h}")
        lin = scene.lineage
        if lin.parent is None:
            text = f"root scene ({html.escape(lin.source or 'unknown source')})"
        else:
            parent = world.scenes.get(lin.parent) if world else None
            # Rich text: everything from the data is escaped.
            name = html.escape(f"{parent.title} ({lin.parent})" if parent else str(lin.parent))
            height = f", camera height {lin.camera_height}" if lin.camera_height else ""
            settings = html.escape(", ".join(f"{k} {v}" for k, v in lin.settings.items()
                                             if k in ("strength", "steps", "model", "unet")
                                             and v is not None))
            yaw = "?" if lin.yaw is None else f"{lin.yaw:.1f}"
            step = "?" if lin.step is None else f"{lin.step:.2f}"
            text = (f"from {name}<br>yaw {yaw}°, step {step}, {html.escape(str(lin.proxy))} proxy"
                    f"{height}<br>restored by <b>{html.escape(str(lin.backend))}</b>"
                    f"{' (' + settings + ')' if settings else ''}"
                    f"{f', seed {lin.seed}' if lin.seed is not None else ''}"
                    f"{f', {lin.seconds:.2f} s' if lin.seconds is not None else ''}")
            if lin.sources:
                text += "<br>fused from " + html.escape(", ".join(
                    f"{src['id']} {abs(100 * src['share']):.0f} %" for src in lin.sources))
        self.lineage.setText(text)
        has_pair = scene.distorted is not None
        self.compare.setEnabled(has_pair)
        self.rerun.setEnabled(has_pair)
        self.version_row.setVisible(has_candidate)
