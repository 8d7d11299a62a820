"""The editor window: a shell that composes the views, panels and docks and shows the
selected scene.

What the editor does lives beside it: the world session (files, undo, autosave,
recovery: `controllers/session.py`), the spawn controller (spawn, grow, re-run,
preview: `controllers/spawning.py`), the menus as data (`controllers/actions.py`)
and every question to the user (`dialogs.py`). The window connects their signals to
the views; they never call back into it.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import QIcon
from PySide6.QtWidgets import (QApplication, QDockWidget, QLabel, QMainWindow, QMenu,
                               QScrollArea, QSplitter, QVBoxLayout, QWidget)

from .bridge import WorldBridge
from ..world.cache import ImageBudget
from .commands import (ConnectCommand, DisconnectCommand, RemoveSceneCommand, SetStartCommand,
                       SetWorldCommand, UpdateSceneCommand)
from .compare import CompareDialog
from .controllers.actions import editor_actions, install
from .controllers.clearance import ClearanceController
from .controllers.depth import DepthController
from .controllers.session import WorldSession, recent_files
from .controllers.spawn_memory import SpawnMemory
from .controllers.spawning import SpawnController
from ..ops.preview import HOLE_COLOUR
from .dialogs import IMAGE_FILTER, IMAGE_SUFFIXES, Dialogs, close_modal_dialogs, install_excepthook
from ..world.document import WorldFileError
from ..grid_view import GridView
from .inspector import SceneInspector, SpawnPanel, WorldPanel
from .jobs import JobManager
from .jobs_panel import JobsPanel
from .keys import HELP_TEXT
from .wording import failure
from .status import status_text
from ..world.model import World, hotspots
from ..base.paths import resource
from ..geometry import walk
from ..pano_view import PanoView

log = logging.getLogger(__name__)
PREVIEW_BANNER = "Preview: the warp before restoration, not a scene"


class MainWindow(QMainWindow):
    def __init__(self, world: World | None = None, document=None, dialogs=None,
                 recovery_folder: Path | None = None):
        super().__init__()
        self.dialogs = dialogs or Dialogs(self)
        self.setWindowIcon(QIcon(str(resource("unroll.svg"))))
        self.resize(1500, 900)
        self.jobs = JobManager(max_workers=1, parent=self)
        self.previews = JobManager(max_workers=1, parent=self)
        # Work for the views (compare at full resolution): never queued behind a spawn, nor
        # cancelled with the previews.
        self.view_jobs = JobManager(max_workers=1, parent=self)
        self.session = WorldSession(self.dialogs, self.jobs, recovery_folder, self)
        self.budget = ImageBudget()
        self.bridge = WorldBridge(self.session.world, self)
        self._closed = False
        self._compare_dialogs: list[CompareDialog] = []

        self.grid = GridView(self.bridge)
        self.grid.watch_jobs(self.jobs)
        self.pano = PanoView()
        splitter = QSplitter()
        splitter.addWidget(self.grid)
        splitter.addWidget(self.pano)
        splitter.setSizes([600, 900])
        self.setCentralWidget(splitter)
        self.spawn_panel = SpawnPanel()
        self.spawn_panel.dialogs = self.dialogs
        self.inspector = SceneInspector()
        self.world_panel = WorldPanel()
        self.inspector_dock = self._dock("Inspector", "inspector", Qt.RightDockWidgetArea,
                                         self.spawn_panel, self.inspector, self.world_panel)
        self.jobs_panel = JobsPanel(self.jobs)
        self.jobs_dock = self._dock("Jobs", "jobs", Qt.BottomDockWidgetArea, self.jobs_panel)
        self.resizeDocks([self.jobs_dock], [170], Qt.Vertical)
        self.resizeDocks([self.inspector_dock], [380], Qt.Horizontal)
        self.status = QLabel()
        self.statusBar().addPermanentWidget(self.status)

        self.spawner = SpawnController(self.session, self.jobs, self.previews,
                                       self.spawn_panel.values, self.dialogs, self)
        self.depth = DepthController(self.session, self.jobs, self.dialogs, self)
        self.clearance = ClearanceController(self.session, self.view_jobs, self.spawn_panel, self)
        self.spawn_memory = SpawnMemory(self.spawn_panel, self.session, self)
        self.actions = install(self, editor_actions(self))
        self._add_recent_menu()
        self._connect()
        self.session.set_world(world or World(), document)

    def _dock(self, title: str, name: str, area, *widgets) -> QDockWidget:
        if len(widgets) == 1:
            content = widgets[0]
        else:
            side = QWidget()
            col = QVBoxLayout(side)
            for w in widgets:
                col.addWidget(w)
            col.addStretch(1)
            content = QScrollArea()
            content.setWidget(side)
            content.setWidgetResizable(True)
        dock = QDockWidget(title, self)
        dock.setObjectName(name)
        dock.setWidget(content)
        self.addDockWidget(area, dock)
        return dock

    def _add_recent_menu(self) -> None:
        self.recent_menu = QMenu("Open &Recent", self)
        self.recent_menu.aboutToShow.connect(self._fill_recent)
        file_menu = self.actions["open"].associatedObjects()[-1]
        file_menu.insertMenu(self.actions["save"], self.recent_menu)

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        for p in recent_files():
            self.recent_menu.addAction(p, lambda p=p: self.session.open(p))
        if not recent_files():
            self.recent_menu.addAction("(none)").setEnabled(False)

    def _connect(self) -> None:
        g, s, sp, push = self.grid, self.session, self.spawner, self.session.push
        g.currentChanged.connect(self.show_scene)
        g.currentChanged.connect(self.clearance.show)
        g.cell_step = sp.cell_step
        g.hintChanged.connect(self.statusBar().showMessage)  # "" clears it
        g.spawnRequested.connect(sp.spawn_towards)
        g.moveRequested.connect(self.move_scene)
        g.connectRequested.connect(lambda a, b: push(ConnectCommand(self.world, a, b)))
        g.disconnectRequested.connect(lambda a, b: push(DisconnectCommand(self.world, a, b)))
        g.deleteRequested.connect(self.delete_scene)
        g.renameRequested.connect(self.rename_dialog)
        g.startRequested.connect(self.set_start)
        g.importRequested.connect(self._import_files)
        g.addHereRequested.connect(lambda cell: self._import_files(
            self.dialogs.open_paths("Add a panorama here", IMAGE_FILTER)[:1], cell))
        self.pano.viewChanged.connect(self._view_changed)
        self.pano.hotspotActivated.connect(self.walk_to)
        self.pano.walkFinished.connect(lambda target: self.grid.select(target, center=True))
        self.spawn_panel.spawnClicked.connect(lambda: sp.spawn_selected(g.current()))
        self.spawn_panel.paramsChanged.connect(sp.schedule_preview)
        self.spawn_panel.previewToggled.connect(sp.preview_toggled)
        self.inspector.renameRequested.connect(self.rename)
        self.inspector.promptRequested.connect(
            lambda sid, text: push(UpdateSceneCommand(self.world, sid, "Edit prompt",
                                                      prompt=text)))
        self.inspector.compareRequested.connect(self.compare)
        self.inspector.rerunRequested.connect(sp.rerun_restoration)
        self.inspector.rehealRequested.connect(sp.reheal)
        self.inspector.keepVersionRequested.connect(sp.keep_version)
        self.world_panel.changeRequested.connect(
            lambda values: push(SetWorldCommand(self.world, **values)))
        for jobs in (self.previews, self.view_jobs):  # before the views ask for new jobs
            s.worldReplaced.connect(jobs.rescope)   # (the session rescopes its own)
        s.worldReplaced.connect(self._world_replaced)
        s.titleChanged.connect(self._title_changed)
        for messenger, ms in ((s, 6000), (sp, 4000), (self.depth, 6000)):
            messenger.message.connect(lambda text, ms=ms: self.statusBar().showMessage(text, ms))
        sp.previewReady.connect(self._show_preview)
        sp.previewEnded.connect(lambda: self.show_scene(g.current() or ""))
        sp.candidateChanged.connect(
            lambda sid: self.show_scene(sid) if g.current() == sid else None)
        self.jobs.jobFailed.connect(lambda job_id, error: self.dialogs.error(
            "Job failed", f"{self.jobs.jobs[job_id].title}\n\n{error}\n\nThe world is unchanged."))

    # -- the session's state, for the views and tests ----------------------------------------
    @property
    def world(self) -> World:
        return self.session.world

    @property
    def undo_stack(self):
        return self.session.undo_stack

    @property
    def document(self):
        return self.session.document

    @property
    def path(self) -> Path | None:
        return self.session.path

    def _world_replaced(self, world: World) -> None:
        self.bridge.detach()
        self.bridge = WorldBridge(world, self)
        self.bridge.changed.connect(self._update_status)
        self.bridge.worldChanged.connect(self._world_settings_changed)
        for signal in (self.bridge.linkAdded, self.bridge.linkRemoved):
            signal.connect(lambda a, b: self._refresh_hotspots(a))
        self.bridge.sceneChanged.connect(lambda sid, field: self._scene_changed(sid, field))
        self.grid.set_bridge(self.bridge)
        self.budget.clear()
        self.world_panel.show_world(world)
        self.spawn_panel.height.setValue(world.camera_height)
        self.spawn_memory.recall()  # before the spacing: a cell's step is the grid's
        self.spawn_panel.set_grid_spacing(world.grid_spacing)
        self.jobs_panel.clear_finished()  # the last world's jobs are not this one's
        self.grid.select(world.start, center=True)
        QTimer.singleShot(0, self.grid.fit_all)
        if world.start is None:
            self.show_scene("")
        self._update_status()

    def _title_changed(self, title: str) -> None:
        self.setWindowTitle(title)
        self.setWindowModified(self.session.is_modified())

    def _update_status(self) -> None:
        self.status.setText(status_text(self.world))
        self.world_panel.show_spacing(self.world)

    def _world_settings_changed(self, field: str) -> None:
        self.world_panel.show_world(self.world)
        if field == "grid_spacing":
            self.spawn_panel.set_grid_spacing(self.world.grid_spacing)
        if field == "camera_height":
            self.spawn_panel.height.setValue(self.world.camera_height)
            self._refresh_hotspots(self.grid.current())  # they stand on the floor

    # -- showing a scene ---------------------------------------------------------------------
    def show_scene(self, sid: str) -> None:
        self.spawner.set_current(sid or None)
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
            self.dialogs.error("Cannot show scene", failure(exc))
            return
        self.budget.touch(scene.panorama)
        candidate = self.spawner.candidate(sid)
        try:
            depth = scene.depth.get() if scene.depth is not None else None
        except (WorldFileError, OSError):
            depth = None
        self.pano.set_panorama(pano if candidate is None else candidate,
                               hotspots(self.world, sid), stretch, depth=depth)
        self.actions["depth"].setEnabled(depth is not None)
        self.actions["stretch"].setEnabled(stretch is not None)
        self.inspector.show_scene(self.world, scene, candidate is not None)

    def _show_preview(self, sid: str, image) -> None:
        if sid == self.grid.current():
            self.pano.set_panorama(image, [], banner=PREVIEW_BANNER)

    def _refresh_hotspots(self, sid: str | None) -> None:
        """The viewer's hotspots follow the links of the scene on screen."""
        if sid and sid == self.grid.current() and not self.pano.banner:
            self.pano.set_hotspots(hotspots(self.world, sid))

    def _scene_changed(self, sid: str, field: str) -> None:
        current = self.grid.current()
        if field == "title" and current and (current, sid) in self.world.links:
            self._refresh_hotspots(current)  # a hotspot's label is its target's title
        elif sid == current and field in ("panorama", "stretch", "depth"):
            self.show_scene(sid)

    def _view_changed(self, yaw, pitch, fov) -> None:
        self.spawn_panel.follow_view(yaw % 360.0)
        self.statusBar().showMessage(f"yaw {yaw:+.1f}°  pitch {pitch:+.1f}°  fov {fov:.0f}°  "
                                     f"frame {self.pano.last_frame_ms:.1f} ms", 3000)

    def walk_to(self, target: str) -> None:
        current = self.grid.current()
        link = self.world.links.get((current, target)) if current else None
        scene = self.world.scenes.get(target)
        if link is None or scene is None or self.pano.walking:
            return
        try:
            target_pano = scene.panorama.get()
            surfaces = [walk.surface_of(self.world, sid) for sid in (current, target)]
        except (WorldFileError, OSError) as exc:
            self.dialogs.error("Cannot walk there", failure(exc))
            return
        self.pano.walk_to(target, target_pano, link.yaw, link.distance, *surfaces)

    # -- small edits (one undo command each) -------------------------------------------------
    def move_scene(self, sid: str, cell) -> None:
        self.session.push(UpdateSceneCommand(self.world, sid, "Move scene", cell=tuple(cell)))

    def rename(self, sid: str, title: str) -> None:
        title = title.strip()
        if sid in self.world.scenes and title and title != self.world.scene(sid).title:
            self.session.push(UpdateSceneCommand(self.world, sid, "Rename scene", title=title))

    def rename_dialog(self, sid: str | None) -> None:
        if sid and sid in self.world.scenes:
            text = self.dialogs.text("Rename scene", "Title:", self.world.scene(sid).title)
            if text is not None:
                self.rename(sid, text)

    def set_start(self, sid: str | None) -> None:
        if sid and sid in self.world.scenes and self.world.start != sid:
            self.session.push(SetStartCommand(self.world, sid))

    def delete_scene(self, sid: str | None) -> None:
        if sid and sid in self.world.scenes:
            self.session.push(RemoveSceneCommand(self.world, sid))

    def _import_files(self, paths: list, cell) -> None:
        if added := (self.session.import_files(paths, cell) if paths else []):
            self.grid.select(added[-1], center=True)

    # -- dialogs that need the panels ---------------------------------------------------------
    def generator_model(self):
        """The Stable Diffusion folder for New from prompt: the panel's, else the configured."""
        from ..restoration.diffusion import configured_model, validate_folder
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
        settings = self.spawn_panel.settings()
        return self.session.new_from_prompt(prompt, folder, settings, width)

    def compare(self, sid: str | None):
        scene = self.world.scenes.get(sid) if sid else None
        if scene is None or scene.distorted is None:
            self.dialogs.error("Compare", "Only spawned scenes have a distorted / restored pair.")
            return None
        candidate = self.spawner.candidate(sid)
        distorted = scene.distorted.get()
        if scene.holes is not None:  # what the depth move revealed, before restoration
            distorted = distorted.copy()
            distorted[scene.holes.get()] = HOLE_COLOUR
        dlg = CompareDialog(scene.title, distorted,
                            scene.panorama.get() if candidate is None else candidate,
                            scene.stretch.get() if scene.stretch is not None else None,
                            (self.pano.yaw, self.pano.pitch, self.pano.hfov), self,
                            self.view_jobs,
                            scene.source_map.get() if scene.source_map is not None else None,
                            tuple(self._source_name(s["id"]) for s in scene.lineage.sources))
        self._compare_dialogs.append(dlg)
        dlg.finished.connect(lambda _: self._compare_dialogs.remove(dlg))
        dlg.show()
        return dlg

    def _source_name(self, sid: str) -> str:
        scene = self.world.scenes.get(sid)
        return f"{scene.title} ({sid})" if scene is not None else sid

    def show_help(self) -> None:
        self.dialogs.information("Keys and mouse", HELP_TEXT)

    def show_about(self) -> None:
        from .. import __version__
        self.dialogs.about("About Unroll", f"Unroll {__version__}\n\nGrow navigable 360° worlds "
                           "from one panorama: move, reproject exactly, restore, repeat.\nAfter "
                           "“Unrolling Virtual Worlds for Immersive Experiences” (Tikhonov & "
                           "Repushko, 2023).")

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
        if not self.session.maybe_save():
            event.ignore()
            return
        self._closed = True
        for jobs in (self.jobs, self.previews, self.view_jobs):
            jobs.shutdown()
        self.session.shutdown()
        event.accept()

    def quit_on_signal(self) -> None:
        """SIGTERM (a logout, `timeout`, `kill`): no questions. Work the user changed stays
        in the recovery file, offered at the next start; untouched work leaves nothing."""
        if self._closed:
            return
        self._closed = True
        for jobs in (self.jobs, self.previews, self.view_jobs):
            jobs.shutdown()
        if self.undo_stack.count():
            self.session.autosave()
            self.session.wait_for_autosave()
            if self.document is not None:
                self.document.close()  # releases the world's lock; the recovery file stays
        else:
            self.session.shutdown()
        close_modal_dialogs()  # their own event loops would outlive quit()
        QApplication.instance().exit(0)  # every loop; run_editor ends before its own

    @property
    def quitting(self) -> bool:  # closed, or SIGTERM: no more questions (dialogs.py)
        return self._closed


def run_editor(path: str | None = None, argv: list[str] | None = None) -> int:
    """Open the editor window: on `path`, or on the built-in demo world."""
    app = QApplication.instance() or QApplication(argv or sys.argv[:1])
    app.setApplicationName("Unroll")
    app.setOrganizationName("Unroll")
    install_excepthook()
    window = MainWindow()
    window.show()
    import signal
    signal.signal(signal.SIGTERM, lambda *_: QTimer.singleShot(0, window.quit_on_signal))
    wake = QTimer(window)  # Python sees a signal only when it runs: wake it now and then
    wake.timeout.connect(lambda: None)
    wake.start(250)
    if not window.session.offer_recovery():
        if path and Path(path).suffix.lower() in IMAGE_SUFFIXES:
            if not window.session.new_from_image(path):  # `unroll pano.jpg`
                return 0 if window.quitting else 1
        elif path:
            if not window.session.open(path):
                return 0 if window.quitting else 1
        else:
            window.session.new_demo_world()
    if window.quitting:  # SIGTERM while a dialog of the start was open
        return 0
    return app.exec()
