"""The editor window: composes the views, owns the world, the undo stack and the jobs.

Views emit requests; this window turns them into undo commands (edits) or jobs
(warp + restoration in worker threads), and keeps the document, the title's
unsaved marker, autosave and crash recovery in step.
"""

from __future__ import annotations

import logging
import os
import sys
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np
from PySide6.QtCore import QSettings, Qt, QTimer
from PySide6.QtGui import QAction, QIcon, QKeySequence, QUndoStack
from PySide6.QtWidgets import (QApplication, QDockWidget, QFileDialog, QInputDialog, QLabel,
                               QMainWindow, QMessageBox, QScrollArea, QSplitter, QVBoxLayout,
                               QWidget)

from . import images, spawn
from .autosave import Autosaver
from .bridge import WorldBridge
from .cache import ImageBudget
from .commands import (AddSceneCommand, ConnectCommand, DisconnectCommand, RemoveSceneCommand,
                       SetWorldCommand,
                       SetStartCommand, UpdateSceneCommand)
from .compare import CompareDialog
from .document import Document, WorldFileError, WorldLockedError
from .grid_view import GridView
from .inspector import SceneInspector, SpawnPanel, WorldPanel
from .jobs import JobManager
from .jobs_panel import JobsPanel
from .model import ImageRef, Lineage, Scene, World, floor_pitch
from .paths import resource
from .pano_view import Hotspot, PanoView
from .recovery import find_recoverable
from .restore import get_restorer, resolve_backend
from .warp import Proxy, warp_panorama

log = logging.getLogger(__name__)
AUTOSAVE_SECONDS = int(os.environ.get("UNROLL_AUTOSAVE_SECONDS", "60"))
PREVIEW_WIDTH = 1024
MAX_STEP = 0.95


EDITOR_PROGRAM = "the Unroll editor"


class Dialogs:
    """The questions the window asks; tests replace it with scripted answers."""

    def __init__(self, parent):
        self.parent = parent

    def error(self, title: str, text: str) -> None:
        QMessageBox.warning(self.parent, title, text)

    def confirm(self, title: str, text: str) -> bool:
        return QMessageBox.question(self.parent, title, text) == QMessageBox.Yes

    def save_discard_cancel(self, text: str) -> str:
        box = QMessageBox.question(self.parent, "Unsaved changes", text,
                                   QMessageBox.Save | QMessageBox.Discard | QMessageBox.Cancel)
        return {QMessageBox.Save: "save", QMessageBox.Discard: "discard"}.get(box, "cancel")

    def open_path(self, title: str, filter: str) -> str | None:
        path, _ = QFileDialog.getOpenFileName(self.parent, title, "", filter)
        return path or None

    def open_paths(self, title: str, filter: str) -> list[str]:
        paths, _ = QFileDialog.getOpenFileNames(self.parent, title, "", filter)
        return paths

    def save_path(self, title: str, filter: str, suggestion: str = "") -> str | None:
        path, _ = QFileDialog.getSaveFileName(self.parent, title, suggestion, filter)
        return path or None

    def text(self, title: str, label: str, value: str) -> str | None:
        text, ok = QInputDialog.getText(self.parent, title, label, text=value)
        return text if ok else None

    def integer(self, title: str, label: str, value: int, lo: int, hi: int) -> int | None:
        number, ok = QInputDialog.getInt(self.parent, title, label, value, lo, hi)
        return number if ok else None


HELP_TEXT = """Grid: click selects · drag a scene to another cell · click a + cell or Ctrl+drag \
into an empty cell to spawn there · Alt+click empty space to spawn off-grid · Shift+drag \
between scenes to connect · right click for rename / start / disconnect / delete · arrows \
select neighbours · F fits · Home goes to the start scene · wheel zooms.

Viewer: drag to look · wheel or +/- zooms · arrows turn · Space toggles the flat view · \
click a hotspot to walk there.

Ctrl+Return spawns from the selected scene in the panel's direction; Ctrl+K compares the \
distorted and restored panoramas; Ctrl+M shows the stretch map."""
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".tif", ".tiff", ".bmp")
IMAGE_FILTER = "Panoramas (*.jpg *.jpeg *.png *.webp *.tif *.tiff *.bmp);;All files (*)"
WORLD_FILTER = "Unroll worlds (*.world)"


class MainWindow(QMainWindow):
    def __init__(self, world: World | None = None, document: Document | None = None,
                 dialogs: Dialogs | None = None, recovery_folder: Path | None = None):
        super().__init__()
        self.dialogs = dialogs or Dialogs(self)
        self.setWindowIcon(QIcon(str(resource("unroll.svg"))))
        self.resize(1500, 900)
        self.undo_stack = QUndoStack(self)
        self.jobs = JobManager(max_workers=1, parent=self)
        self.previews = JobManager(max_workers=1, parent=self)
        self.autosaver = Autosaver(recovery_folder, self)
        self._closed = False
        self.budget = ImageBudget()
        self.document: Document | None = None
        self.path: Path | None = None
        self.world = World()
        self.bridge = WorldBridge(self.world, self)
        self.candidates: dict[str, tuple] = {}
        self._preview_job = None
        self._compare_dialogs = []
        self.recovery = self.autosaver.slot

        self.grid = GridView(self.bridge)
        self.pano = PanoView()
        splitter = QSplitter()
        splitter.addWidget(self.grid)
        splitter.addWidget(self.pano)
        splitter.setSizes([600, 900])
        self.setCentralWidget(splitter)

        self.spawn_panel = SpawnPanel()
        self.inspector = SceneInspector()
        self.world_panel = WorldPanel()
        side = QWidget()
        col = QVBoxLayout(side)
        col.addWidget(self.spawn_panel)
        col.addWidget(self.inspector)
        col.addWidget(self.world_panel)
        col.addStretch(1)
        scroll = QScrollArea()
        scroll.setWidget(side)
        scroll.setWidgetResizable(True)
        dock = QDockWidget("Inspector", self)
        dock.setObjectName("inspector")
        dock.setWidget(scroll)
        self.addDockWidget(Qt.RightDockWidgetArea, dock)
        self.jobs_panel = JobsPanel(self.jobs)
        jobs_dock = QDockWidget("Jobs", self)
        jobs_dock.setObjectName("jobs")
        jobs_dock.setWidget(self.jobs_panel)
        self.addDockWidget(Qt.BottomDockWidgetArea, jobs_dock)
        self.resizeDocks([jobs_dock], [150], Qt.Vertical)
        self.resizeDocks([dock], [380], Qt.Horizontal)
        self.status = QLabel()
        self.statusBar().addPermanentWidget(self.status)

        self._build_actions(dock, jobs_dock)
        self._connect()
        self.autosave_timer = QTimer(self)
        self.autosave_timer.setInterval(AUTOSAVE_SECONDS * 1000)
        self.autosave_timer.timeout.connect(self.autosave)
        self.autosave_timer.start()
        self.set_world(world or World(), document)

    # -- setup -------------------------------------------------------------------------------
    def _build_actions(self, dock, jobs_dock) -> None:
        def act(menu, text, slot, shortcut=None, tip=None):
            a = QAction(text, self)
            if shortcut:
                a.setShortcut(shortcut)
            if tip:
                a.setStatusTip(tip)
            a.triggered.connect(slot)
            menu.addAction(a)
            return a

        m = self.menuBar().addMenu("&File")
        act(m, "New demo world", lambda: self.new_demo_world(), QKeySequence.New,
            "A new world on the procedural demo plaza")
        act(m, "New from panorama…", self.new_from_image_dialog)
        self.prompt_action = act(m, "New from prompt…", self.new_from_prompt_dialog,
                                 tip="Generate the first panorama with a Stable Diffusion model "
                                     "(set one in the spawn panel's Model field or "
                                     "UNROLL_DIFFUSION_MODEL)")
        act(m, "&Open…", self.open_dialog, QKeySequence.Open)
        self.recent_menu = m.addMenu("Open &Recent")
        self.recent_menu.aboutToShow.connect(self._fill_recent)
        m.addSeparator()
        self.save_action = act(m, "&Save", self.save, QKeySequence.Save)
        act(m, "Save &As…", self.save_as_dialog, QKeySequence.SaveAs)
        m.addSeparator()
        act(m, "&Import panorama…", self.import_dialog, "Ctrl+I",
            "Add panoramas as new unlinked scenes (or drop files on the grid)")
        act(m, "Import &tour…", self.import_tour_dialog,
            tip="A new world from a Pannellum tour, an Unroll web bundle or a Marzipano tour")
        self.export_menu = m.addMenu("&Export")
        for fmt, label in (("web", "Web tour (opens offline)…"), ("pannellum", "Pannellum tour…"),
                           ("marzipano", "Marzipano tour…")):
            act(self.export_menu, label, lambda _=False, fmt=fmt: self.export_dialog(fmt))
            act(self.export_menu, label.replace("…", " as .zip…"),
                lambda _=False, fmt=fmt: self.export_dialog(fmt, as_zip=True))
        m.addSeparator()
        act(m, "&Quit", self.close, QKeySequence.Quit)

        m = self.menuBar().addMenu("&Edit")
        undo = self.undo_stack.createUndoAction(self, "&Undo")
        undo.setShortcut(QKeySequence.Undo)
        redo = self.undo_stack.createRedoAction(self, "&Redo")
        redo.setShortcut(QKeySequence.Redo)
        m.addAction(undo)
        m.addAction(redo)
        m.addSeparator()
        act(m, "&Spawn neighbour", self.spawn_from_panel, "Ctrl+Return")
        act(m, "&Grow around selection…", self.grow_dialog, "Ctrl+Shift+G",
            "Fill the grid breadth-first around the selected scene (one undo step)")
        act(m, "Re&name scene…", lambda: self.rename_dialog(self.grid.current()), "F2")
        act(m, "Set as s&tart scene", lambda: self.set_start(self.grid.current()))
        act(m, "&Delete scene", lambda: self.delete_scene(self.grid.current()))

        m = self.menuBar().addMenu("&View")
        act(m, "&Fit world in grid", self.grid.fit_all, "Ctrl+0")
        self.flat_action = act(m, "F&lat panorama", lambda on: self.pano.set_flat(on), "Ctrl+L")
        self.flat_action.setCheckable(True)
        self.stretch_action = act(m, "&Stretch map overlay",
                                  lambda on: self.pano.set_overlays(stretch=on), "Ctrl+M")
        self.stretch_action.setCheckable(True)
        self.gridlines_action = act(m, "&Yaw/pitch grid", lambda on: self.pano.set_overlays(grid=on),
                                    "Ctrl+G")
        self.gridlines_action.setCheckable(True)
        act(m, "&Compare distorted / restored…", lambda: self.compare(self.grid.current()),
            "Ctrl+K")
        m.addSeparator()
        m.addAction(dock.toggleViewAction())
        m.addAction(jobs_dock.toggleViewAction())

        m = self.menuBar().addMenu("&Help")
        act(m, "&Keys and mouse", self.show_help, QKeySequence.HelpContents)
        act(m, "&About Unroll", self.show_about)

    def _connect(self) -> None:
        g = self.grid
        g.currentChanged.connect(self.show_scene)
        g.spawnRequested.connect(self.spawn_from_grid)
        g.moveRequested.connect(self.move_scene)
        g.connectRequested.connect(lambda a, b: self.push(ConnectCommand(self.world, a, b)))
        g.disconnectRequested.connect(lambda a, b: self.push(DisconnectCommand(self.world, a, b)))
        g.deleteRequested.connect(self.delete_scene)
        g.renameRequested.connect(self.rename_dialog)
        g.startRequested.connect(self.set_start)
        g.importRequested.connect(self.import_images)
        self.pano.viewChanged.connect(self._view_changed)
        self.pano.hotspotActivated.connect(self.walk_to)
        self.pano.walkFinished.connect(self._walk_done)
        self.spawn_panel.spawnClicked.connect(self.spawn_from_panel)
        self.spawn_panel.paramsChanged.connect(self._schedule_preview)
        self.spawn_panel.previewToggled.connect(self._preview_toggled)
        self.inspector.renameRequested.connect(self.rename)
        self.inspector.promptRequested.connect(
            lambda sid, text: self.push(UpdateSceneCommand(self.world, sid, "Edit prompt",
                                                           prompt=text)))
        self.inspector.compareRequested.connect(self.compare)
        self.inspector.rerunRequested.connect(self.rerun_restoration)
        self.inspector.keepVersionRequested.connect(self.keep_version)
        self.world_panel.changeRequested.connect(
            lambda values: self.push(SetWorldCommand(self.world, **values)))
        self.undo_stack.cleanChanged.connect(self._update_title)
        self.undo_stack.indexChanged.connect(self._update_title)
        self.jobs.jobEnded.connect(self._job_ended)
        self.jobs.jobChanged.connect(self._job_changed)
        self.jobs.jobEnded.connect(lambda _: self.autosave())
        self._preview_timer = QTimer(self)
        self._preview_timer.setSingleShot(True)
        self._preview_timer.setInterval(40)
        self._preview_timer.timeout.connect(self._run_preview)

    # -- world lifecycle ---------------------------------------------------------------------
    def set_world(self, world: World, document: Document | None = None,
                  path: Path | None = None, modified: bool = False) -> None:
        old_doc = self.document
        self.world = world
        self.document = document
        self.path = Path(document.path) if document else (Path(path) if path else None)
        self.bridge.detach()
        self.bridge = WorldBridge(world, self)
        self.bridge.changed.connect(self._update_title)
        self.bridge.worldChanged.connect(self._world_settings_changed)
        self.grid.set_bridge(self.bridge)
        self.undo_stack.clear()
        self.candidates.clear()
        self.budget.clear()
        if old_doc is not None and old_doc is not document:
            old_doc.close()
        self.autosaver.reset()
        self._modified_without_undo = modified
        self.world_panel.show_world(world)
        self.spawn_panel.height.setValue(world.camera_height)
        self.grid.select(world.start, center=True)
        QTimer.singleShot(0, self.grid.fit_all)
        if world.start is None:
            self.show_scene("")
        self._update_title()
        if self.path:
            self._add_recent(self.path)

    def _world_settings_changed(self, field: str) -> None:
        self.world_panel.show_world(self.world)
        if field == "camera_height":
            self.spawn_panel.height.setValue(self.world.camera_height)
            self.show_scene(self.grid.current() or "")  # hotspots stand on the floor

    def is_modified(self) -> bool:
        return not self.undo_stack.isClean() or self._modified_without_undo

    def _update_title(self, *_) -> None:
        name = self.path.name if self.path else f"{self.world.title} (not saved)"
        if self.document is not None and self.document.read_only:
            name += " [read-only]"
        self.setWindowTitle(f"{name}[*] — Unroll")
        self.setWindowModified(self.is_modified())
        n = len(self.world.scenes)
        self.status.setText(f"{n} scene{'s' * (n != 1)}, {len(self.world.links)} links")

    def push(self, command) -> None:
        try:
            self.undo_stack.push(command)
        except Exception as exc:  # noqa: BLE001 — a refused edit is reported, not fatal
            self.dialogs.error("Cannot do that", str(exc))

    # -- showing a scene ---------------------------------------------------------------------
    def show_scene(self, sid: str) -> None:
        scene = self.world.scenes.get(sid) if sid else None
        if scene is None or scene.panorama is None:
            self.pano.set_panorama(None)
            self.inspector.show_scene(self.world, None)
            return
        try:
            pano = scene.panorama.get()
            stretch = scene.stretch.get() if scene.stretch is not None else None
        except (WorldFileError, OSError) as exc:
            self.pano.placeholder_text = str(exc)
            self.pano.set_panorama(None)
            self.dialogs.error("Cannot show scene", str(exc))
            return
        self.budget.touch(scene.panorama)
        if sid in self.candidates:
            pano = self.candidates[sid][0]
        self.pano.set_panorama(pano, self.hotspots(sid), stretch)
        self.stretch_action.setEnabled(stretch is not None)
        self.inspector.show_scene(self.world, scene, sid in self.candidates)
        if self.spawn_panel.preview.isChecked():
            self._schedule_preview()

    def hotspots(self, sid: str) -> list[Hotspot]:
        out = []
        for link in self.world.links_from(sid):
            target = self.world.scenes.get(link.target)
            if target is not None:
                out.append(Hotspot(link.target, link.yaw,
                                   floor_pitch(link.distance, self.world.camera_height),
                                   target.title))
        return out

    def _view_changed(self, yaw, pitch, fov) -> None:
        self.spawn_panel.follow_view(yaw % 360.0)
        self.statusBar().showMessage(f"yaw {yaw:+.1f}°  pitch {pitch:+.1f}°  fov {fov:.0f}°  "
                                     f"frame {self.pano.last_frame_ms:.1f} ms", 3000)

    # -- walking -----------------------------------------------------------------------------
    def walk_to(self, target: str) -> None:
        current = self.grid.current()
        link = self.world.links.get((current, target)) if current else None
        scene = self.world.scenes.get(target)
        if link is None or scene is None or self.pano.walking:
            return
        try:
            target_pano = scene.panorama.get()
        except (WorldFileError, OSError) as exc:
            self.dialogs.error("Cannot walk there", str(exc))
            return
        proxy = Proxy.make("floor", self.world.camera_height)
        self.pano.walk_to(target, target_pano, link.yaw, link.distance, proxy, proxy)

    def _walk_done(self, target: str) -> None:
        self.grid.select(target, center=True)

    # -- spawning ----------------------------------------------------------------------------
    def spawn_from_panel(self) -> None:
        sid = self.grid.current()
        if not sid:
            self.dialogs.error("Spawn", "Select the scene to spawn from first.")
            return
        self.spawn(sid, self.spawn_panel.yaw, self.spawn_panel.step.value(), None)

    def spawn_from_grid(self, parent: str, yaw: float, factor: float, cell) -> None:
        step = self.spawn_panel.step.value() * factor
        self.spawn(parent, yaw, step, cell)

    def spawn(self, parent_id: str, yaw: float, step: float, cell=None):
        parent = self.world.scenes.get(parent_id)
        if parent is None or parent.panorama is None:
            return None
        if step >= 1.0:
            self.dialogs.error("Spawn", f"A step of {step:.2f} reaches past the sphere of the "
                               f"scene (it must be below 1); spawn closer.")
            return None
        step = min(step, MAX_STEP)
        proxy, height = self.spawn_panel.proxy_params()
        request = spawn.SpawnRequest(parent_id, round(yaw % 360.0, 3), round(step, 4), proxy,
                                     height, self.spawn_panel.settings(self.world),
                                     cell=tuple(cell) if cell is not None else None)
        source = parent.panorama  # decoded in the worker if it is not in memory yet

        def run(progress, cancel):
            return spawn.spawn_scene(source.get(), request, progress, cancel)

        job = self.jobs.submit(f"Spawn from {parent.title} → yaw {request.yaw:.0f}°, "
                               f"step {request.step:.2f}", run, kind="spawn")
        factor = step / max(self.spawn_panel.step.value(), 1e-6)
        self.grid.add_placeholder(job.id, parent_id, request.yaw, factor, request.cell,
                                  "Spawning…")
        job.meta["on_done"] = self._spawn_done
        return job

    def _job_changed(self, job_id: int) -> None:
        job = self.jobs.jobs.get(job_id)
        if job is not None and job.kind == "spawn" and job.total:
            self.grid.set_placeholder_progress(job_id, job.done / job.total)

    def _job_ended(self, job_id: int) -> None:
        job = self.jobs.jobs.get(job_id)
        if job is None or job.meta.get("handled"):
            return
        job.meta["handled"] = True
        if job.kind == "spawn":
            self.grid.remove_placeholder(job_id)
        if job.state.value == "failed":
            self.dialogs.error("Job failed", f"{job.title}\n\n{job.error}\n\nThe world is "
                               f"unchanged.")
        elif job.state.value == "finished" and job.meta.get("on_done"):
            job.meta["on_done"](job.result)

    def _spawn_done(self, result: spawn.SpawnResult) -> None:
        if result.request.parent not in self.world.scenes:
            return  # the parent was deleted meanwhile
        scene = spawn.make_spawned_scene(self.world, result)
        pairs = spawn.links_for(self.world, scene, result.request.parent, grid_neighbours=True)
        self.push(AddSceneCommand(self.world, scene, pairs, f"Spawn {scene.title}"))

    # -- growing ---------------------------------------------------------------------------
    def grow_dialog(self) -> None:
        sid = self.grid.current()
        if not sid:
            self.dialogs.error("Grow", "Select the scene to grow around first.")
            return
        rings = self.dialogs.integer("Grow", "Rings of neighbours (4-neighbour moves):", 1, 1, 6)
        if rings:
            self.grow(sid, rings)

    def grow(self, sid: str, rings: int):
        """Spawn every missing cell within `rings` moves, in one job and one undo step."""
        try:
            plan = spawn.plan_grow(self.world, sid, rings)
        except Exception as exc:  # noqa: BLE001 — e.g. an off-grid centre
            self.dialogs.error("Grow", str(exc))
            return None
        if not plan:
            self.statusBar().showMessage("Nothing to grow: those cells are filled", 4000)
            return None
        step = round(self.spawn_panel.step.value(), 4)
        proxy, height = self.spawn_panel.proxy_params()
        settings = self.spawn_panel.settings(self.world)
        sources = {s.cell: s.panorama for s in self.world.scenes.values() if s.cell is not None}

        def run(progress, cancel):
            made, results = {}, []
            for k, g in enumerate(plan):
                parent = made.get(g.parent_cell)
                pano = parent.panorama if parent is not None else sources[g.parent_cell].get()
                request = spawn.SpawnRequest("?", g.yaw, step, proxy, height, settings,
                                             cell=g.cell)
                result = spawn.spawn_scene(pano, request, None, cancel)
                made[g.cell] = result
                results.append((g, result))
                progress(k + 1, len(plan))
            return results

        job = self.jobs.submit(f"Grow {rings} ring(s) around {self.world.scene(sid).title} "
                               f"({len(plan)} scenes)", run, kind="grow")
        job.meta["on_done"] = self._grow_done
        return job

    def _grow_done(self, results) -> None:
        self.undo_stack.beginMacro(f"Grow {len(results)} scenes")
        try:
            for g, result in results:
                parent = self.world.scene_at(g.parent_cell)
                if parent is None or self.world.scene_at(g.cell) is not None:
                    continue  # the grid changed while the job ran
                result = replace(result, request=replace(result.request, parent=parent.id))
                scene = spawn.make_spawned_scene(self.world, result)
                pairs = spawn.links_for(self.world, scene, parent.id, grid_neighbours=True)
                self.push(AddSceneCommand(self.world, scene, pairs, f"Spawn {scene.title}"))
        finally:
            self.undo_stack.endMacro()

    # -- re-running restoration --------------------------------------------------------------
    def rerun_restoration(self, sid: str) -> None:
        scene = self.world.scenes.get(sid)
        if scene is None or scene.distorted is None or scene.stretch is None:
            return
        settings = self.spawn_panel.settings(self.world)
        distorted, stretch = scene.distorted, scene.stretch
        backend = resolve_backend(settings.backend)

        def run(progress, cancel):
            return get_restorer(backend).restore(distorted.get(), stretch.get(), settings,
                                                 progress, cancel)

        job = self.jobs.submit(f"Restore {scene.title} again ({backend})", run, kind="restore")
        job.meta["on_done"] = lambda image: self._candidate_ready(sid, image, backend, settings)

    def _candidate_ready(self, sid, image, backend, settings) -> None:
        if sid not in self.world.scenes:
            return
        self.candidates[sid] = (image, backend, settings)
        if self.grid.current() == sid:
            self.show_scene(sid)

    def keep_version(self, sid: str, keep_new: bool) -> None:
        candidate = self.candidates.pop(sid, None)
        if candidate is None or sid not in self.world.scenes:
            return
        if keep_new:
            image, backend, settings = candidate
            scene = self.world.scene(sid)
            lineage = replace(scene.lineage, backend=backend, settings=settings.to_dict(),
                              seed=settings.seed)
            self.push(UpdateSceneCommand(self.world, sid, "Keep new restoration",
                                         panorama=ImageRef(image),
                                         thumbnail=ImageRef(images.thumbnail(image)),
                                         lineage=lineage))
        self.show_scene(sid)

    # -- live preview of the warp ------------------------------------------------------------
    def _preview_toggled(self, on: bool) -> None:
        if on:
            self._schedule_preview()
        else:
            self.previews.cancel_all()
            self.show_scene(self.grid.current() or "")

    def _schedule_preview(self) -> None:
        if self.spawn_panel.preview.isChecked():
            self._preview_timer.start()

    def _run_preview(self) -> None:
        sid = self.grid.current()
        scene = self.world.scenes.get(sid) if sid else None
        if scene is None or not self.spawn_panel.preview.isChecked():
            return
        pano = scene.panorama.get()
        if pano.shape[1] > PREVIEW_WIDTH:
            small = _downscale(pano, PREVIEW_WIDTH)
        else:
            small = pano
        yaw, step = self.spawn_panel.yaw, self.spawn_panel.step.value()
        proxy, height = self.spawn_panel.proxy_params()
        self.previews.cancel_all()
        job = self.previews.submit("preview", lambda p, c: warp_panorama(small, yaw, step, proxy,
                                                                          height))
        job.meta["sid"] = sid
        self._preview_job = job.id
        self.previews.jobFinished.connect(self._preview_done, Qt.UniqueConnection)

    def _preview_done(self, job_id: int, image) -> None:
        if job_id != self._preview_job or not self.spawn_panel.preview.isChecked():
            return
        self.pano.set_panorama(image, [])
        self.previews.clear_ended()

    # -- edits -------------------------------------------------------------------------------
    def move_scene(self, sid: str, cell) -> None:
        self.push(UpdateSceneCommand(self.world, sid, "Move scene", cell=tuple(cell)))

    def rename(self, sid: str, title: str) -> None:
        title = title.strip()
        if sid in self.world.scenes and title and title != self.world.scene(sid).title:
            self.push(UpdateSceneCommand(self.world, sid, "Rename scene", title=title))

    def rename_dialog(self, sid: str | None) -> None:
        if not sid or sid not in self.world.scenes:
            return
        text = self.dialogs.text("Rename scene", "Title:", self.world.scene(sid).title)
        if text is not None:
            self.rename(sid, text)

    def set_start(self, sid: str | None) -> None:
        if sid and sid in self.world.scenes and self.world.start != sid:
            self.push(SetStartCommand(self.world, sid))

    def delete_scene(self, sid: str | None) -> None:
        if sid and sid in self.world.scenes:
            self.push(RemoveSceneCommand(self.world, sid))

    # -- files -------------------------------------------------------------------------------
    def maybe_save(self) -> bool:
        """Ask about unsaved changes; False if the user cancelled."""
        if not self.is_modified():
            return True
        answer = self.dialogs.save_discard_cancel(
            f"Save the changes to {self.path.name if self.path else self.world.title}?")
        if answer == "save":
            return self.save()
        return answer == "discard"

    def new_demo_world(self, width: int = 2048):
        if not self.maybe_save():
            return None
        job = self.jobs.submit("Render the demo world",
                               lambda p, c: spawn.demo_world(width), kind="world")
        job.meta["on_done"] = lambda world: self.set_world(world, modified=True)
        return job

    def new_from_image_dialog(self) -> None:
        path = self.dialogs.open_path("New world from a panorama", IMAGE_FILTER)
        if path and self.maybe_save():
            try:
                self.set_world(spawn.world_from_image(path), modified=True)
            except images.ImageLoadError as exc:
                self.dialogs.error("Cannot use this image", str(exc))

    def generator_model(self):
        from .diffusion import configured_model, validate_folder
        text = self.spawn_panel.model.text().strip()
        folder = Path(text) if text else configured_model()
        if folder is None or validate_folder(folder):
            return None
        return folder

    def new_from_prompt_dialog(self) -> None:
        folder = self.generator_model()
        if folder is None:
            self.dialogs.error("New from prompt", "No Stable Diffusion model is configured: "
                               "choose an ONNX model folder in the spawn panel (backend "
                               "diffusion, Model …) or set UNROLL_DIFFUSION_MODEL.")
            return
        prompt = self.dialogs.text("New world from a prompt", "Prompt:", self.world.prompt)
        if prompt:
            self.new_from_prompt(prompt, folder)

    def new_from_prompt(self, prompt: str, folder, width: int = 1024):
        if not self.maybe_save():
            return None
        from .restore import RestoreSettings
        settings = RestoreSettings(backend="diffusion", seed=self.spawn_panel.seed.value(),
                                   steps=self.spawn_panel.steps.value())

        def run(progress, cancel):
            return spawn.world_from_prompt(prompt, folder, width, settings, None, progress,
                                           cancel)

        job = self.jobs.submit(f"Generate “{prompt[:30]}”", run, kind="world")
        job.meta["on_done"] = lambda world: self.set_world(world, modified=True)
        return job

    def open_dialog(self) -> None:
        path = self.dialogs.open_path("Open world", WORLD_FILTER)
        if path:
            self.open(path)

    def open(self, path) -> bool:
        if not self.maybe_save():
            return False
        try:
            try:
                world, doc = Document.open(path, lock=True, timeout=0, program=EDITOR_PROGRAM)
            except WorldLockedError as exc:
                # Open elsewhere: show it, but never write over the other writer's work.
                world, doc = Document.open(path, read_only=True)
                doc.locking, doc.program = True, EDITOR_PROGRAM  # Save As takes the new lock
                self.dialogs.error("Opened read-only", f"{exc}.\n\nIt is open read-only "
                                   "here; Save As keeps your changes in another file.")
        except WorldFileError as exc:
            self.dialogs.error("Cannot open world", str(exc))
            return False
        self.set_world(world, doc)
        return True

    def save(self) -> bool:
        if self.path is None or (self.document is not None and self.document.read_only):
            return self.save_as_dialog()
        return self._save_to(self.path)

    def save_as_dialog(self) -> bool:
        path = self.dialogs.save_path("Save world as", WORLD_FILTER,
                                      f"{self.world.title}.world")
        if not path:
            return False
        if not path.endswith(".world"):
            path += ".world"
        return self._save_to(Path(path))

    def _save_to(self, path: Path) -> bool:
        QApplication.setOverrideCursor(Qt.WaitCursor)
        try:
            if self.document is not None and self.document.path.resolve() == path.resolve():
                self.document.save(self.world)
            elif self.document is not None:
                self.document.save_as(self.world, path)
            else:
                self.document = Document.create(self.world, path, lock=True,
                                                program=EDITOR_PROGRAM, timeout=0)
        except (OSError, WorldFileError, Exception) as exc:  # noqa: BLE001 — report, keep work
            log.error("save failed: %s", traceback.format_exc())
            self.dialogs.error("Save failed", f"{path}: {exc}\n\nYour work is still open and "
                               "the file on disk is unchanged.")
            return False
        finally:
            QApplication.restoreOverrideCursor()
        self.path = path
        self._modified_without_undo = False
        self.undo_stack.setClean()
        self.autosaver.reset()
        self._add_recent(path)
        self._update_title()
        self.statusBar().showMessage(f"Saved {path}", 4000)
        return True

    def export_dialog(self, fmt: str, as_zip: bool = False) -> None:
        path = self.dialogs.save_path(f"Export {fmt} bundle", "Zip archives (*.zip)" if as_zip
                                      else "Folders (*)", f"{self.world.title}")
        if path:
            self.export(Path(path), fmt, as_zip)

    def export(self, out: Path, fmt: str = "web", as_zip: bool = False):
        """Export in a job (scene by scene, with progress, cancellable)."""
        from . import export
        if not self.world.scenes:
            self.dialogs.error("Export", "The world has no scenes.")
            return None
        snapshot = self.world.copy_structure()

        def run(progress, cancel):
            return export.export_world(snapshot, out, fmt, as_zip, None, progress, cancel)

        job = self.jobs.submit(f"Export {fmt}{' .zip' if as_zip else ''} to {out.name}", run,
                               kind="export")
        job.meta["on_done"] = lambda path: self.statusBar().showMessage(f"Exported {path}", 6000)
        return job

    def import_tour_dialog(self) -> None:
        path = self.dialogs.open_path("Import tour", "Tours (*.json *.html *.htm *.js *.zip);;"
                                                      "All files (*)")
        if path:
            self.import_tour(path)

    def import_tour(self, path) -> bool:
        from .tour_import import TourImportError, import_tour
        if not self.maybe_save():
            return False
        try:
            world = import_tour(path)
        except (TourImportError, OSError) as exc:
            self.dialogs.error("Cannot import tour", str(exc))
            return False
        self.set_world(world, modified=True)
        return True

    def import_dialog(self) -> None:
        paths = self.dialogs.open_paths("Import panoramas", IMAGE_FILTER)
        if paths:
            self.import_images(paths, None)

    def import_images(self, paths: list, cell=None) -> None:
        """Add panoramas as new unlinked scenes (one undo step each).

        A dropped world file opens it; a dropped tour (.zip, .json, .html, .js) imports it.
        """
        if len(paths) == 1 and Path(paths[0]).suffix.lower() == ".world":
            self.open(paths[0])
            return
        if len(paths) == 1 and Path(paths[0]).suffix.lower() in (".zip", ".json", ".html",
                                                                 ".htm", ".js"):
            self.import_tour(paths[0])
            return
        for n, path in enumerate(paths):
            try:
                pano = images.load_panorama(path)
            except images.ImageLoadError as exc:
                self.dialogs.error("Cannot import", str(exc))
                continue
            target = self._free_cell(tuple(cell) if cell is not None else None, n)
            sid = self.world.new_scene_id()
            scene = Scene(sid, Path(path).stem, (0.0, 0.0), target, self.world.prompt,
                          Lineage(source=f"import:{Path(path).name}"), ImageRef(pano),
                          ImageRef(images.thumbnail(pano)))
            self.push(AddSceneCommand(self.world, scene, [], f"Import {scene.title}"))
            self.grid.select(sid, center=True)

    def _free_cell(self, near, n: int):
        taken = {s.cell for s in self.world.scenes.values()}
        if near is not None and near not in taken:
            return near
        cols = [c[0] for c in taken if c] or [0]
        rows = [c[1] for c in taken if c] or [0]
        row = max(rows) + 2
        col = min(cols)
        while (col, row) in taken:
            col += 1
        return (col, row)

    def _add_recent(self, path: Path) -> None:
        settings = QSettings("Unroll", "Unroll")
        recent = [p for p in settings.value("recent", [], list) if p != str(path)]
        settings.setValue("recent", [str(path)] + recent[:9])

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        recent = QSettings("Unroll", "Unroll").value("recent", [], list)
        for p in recent:
            self.recent_menu.addAction(p, lambda p=p: self.open(p))
        if not recent:
            self.recent_menu.addAction("(none)").setEnabled(False)

    # -- autosave and recovery ---------------------------------------------------------------
    def autosave(self) -> None:
        """Write unsaved work to this session's recovery file (in the background)."""
        if self._closed or not self.is_modified():
            return
        marker = (self.undo_stack.index(), len(self.world.scenes), id(self.world))
        self.autosaver.request(self.world, self.document, self.path, marker)

    def wait_for_autosave(self, timeout: float = 30.0) -> None:
        self.autosaver.wait(timeout)

    def offer_recovery(self) -> bool:
        """At start: offer the newest recovery file left by a crash. True if recovered."""
        found = find_recoverable(self.recovery.folder, exclude=self.recovery.world_path)
        if not found:
            return False
        rec = found[0]
        where = rec.original or "a world that was never saved"
        if not self.dialogs.confirm("Recover unsaved work?",
                                    f"Unroll did not close properly. Recover the unsaved "
                                    f"changes to {where} (“{rec.title}”)?"):
            for r in found:
                _remove(r.world, r.note)
            return False
        try:
            world, doc = Document.open(rec.world)
        except WorldFileError as exc:
            self.dialogs.error("Cannot recover", str(exc))
            return False
        # Keep working from the recovered copy; saving writes to the original path.
        self.set_world(world, None, Path(rec.original) if rec.original else None, modified=True)
        self._recovered_from = doc  # the recovered images load from it until saved elsewhere
        for r in found[1:]:
            _remove(r.world, r.note)
        _remove(None, rec.note)
        self._recovered_files = (rec.world,)
        return True

    def show_help(self) -> None:
        QMessageBox.information(self, "Keys and mouse", HELP_TEXT)

    def show_about(self) -> None:
        from . import __version__
        QMessageBox.about(self, "About Unroll",
                          f"Unroll {__version__}\n\nGrow navigable 360° worlds from one "
                          "panorama: move, reproject exactly, restore, repeat.\nAfter "
                          "“Unrolling Virtual Worlds for Immersive Experiences” (Tikhonov & "
                          "Repushko, 2023).")

    # -- compare -----------------------------------------------------------------------------
    def compare(self, sid: str | None) -> None:
        scene = self.world.scenes.get(sid) if sid else None
        if scene is None or scene.distorted is None:
            self.dialogs.error("Compare", "Only spawned scenes have a distorted / restored pair.")
            return
        restored = self.candidates[sid][0] if sid in self.candidates else scene.panorama.get()
        dlg = CompareDialog(scene.title, scene.distorted.get(), restored,
                            scene.stretch.get() if scene.stretch is not None else None,
                            (self.pano.yaw, self.pano.pitch, self.pano.hfov), self)
        self._compare_dialogs.append(dlg)
        dlg.finished.connect(lambda _: self._compare_dialogs.remove(dlg))
        dlg.show()
        return dlg

    # -- closing -----------------------------------------------------------------------------
    def closeEvent(self, event) -> None:
        if self._closed:
            event.accept()
            return
        active = self.jobs.active()
        if active and not self.dialogs.confirm(
                "Jobs are running", f"{len(active)} job(s) are still running. Cancel them and "
                                    "close?"):
            event.ignore()
            return
        if not self.maybe_save():
            event.ignore()
            return
        self._closed = True
        self.jobs.shutdown()
        self.previews.shutdown()
        self.autosave_timer.stop()
        self.autosaver.shutdown()
        if getattr(self, "_recovered_from", None) is not None:
            self._recovered_from.close()
            for f in self._recovered_files:
                _remove(f, None)
        if self.document is not None:
            self.document.close()
        event.accept()


def _remove(world: Path | None, note: Path | None) -> None:
    for p in (world, note):
        if p is not None:
            for q in (p, p.with_name(p.name + "-journal")):
                try:
                    q.unlink()
                except FileNotFoundError:
                    pass


def _downscale(pano: np.ndarray, width: int) -> np.ndarray:
    import cv2
    return cv2.resize(pano, (width, width // 2), interpolation=cv2.INTER_AREA)


def run_editor(path: str | None = None, argv: list[str] | None = None) -> int:
    """Open the editor window: on `path`, or on the built-in demo world."""
    app = QApplication.instance() or QApplication(argv or sys.argv[:1])
    app.setApplicationName("Unroll")
    app.setOrganizationName("Unroll")
    _install_excepthook()
    window = MainWindow()
    window.show()
    recovered = window.offer_recovery()
    if not recovered:
        if path and Path(path).suffix.lower() in IMAGE_SUFFIXES:
            try:  # `unroll pano.jpg`: a new world on that panorama
                window.set_world(spawn.world_from_image(path), modified=True)
            except images.ImageLoadError as exc:
                window.dialogs.error("Cannot use this image", str(exc))
                return 1
        elif path:
            if not window.open(path):
                return 1
        else:
            window.new_demo_world()
    return app.exec()


def _install_excepthook() -> None:
    def hook(kind, value, tb):
        text = "".join(traceback.format_exception(kind, value, tb))
        log.error("unhandled exception:\n%s", text)
        sys.stderr.write(text)
        app = QApplication.instance()
        if app is not None and app.activeWindow() is not None:
            QMessageBox.critical(app.activeWindow(), "Unexpected error",
                                 f"{value}\n\nYour work is still open; please save it.")
    sys.excepthook = hook
