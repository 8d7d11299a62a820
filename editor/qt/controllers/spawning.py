"""The spawn controller: spawn, grow, re-run restoration, re-heal, the live warp preview.

Reads one `SpawnValues` from the spawn panel per request, runs the work as jobs
(snapshot in, result out) and applies what comes back through the session's undo
stack with the operations of `editor.ops.spawn`. Each job carries its own completion
(`on_done`) and, for the grid, a `Pending` placeholder. Results for the window
(preview frames, candidate versions) leave as signals; it never calls the window.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
from PySide6.QtCore import QObject, QSettings, QTimer, Signal

from ...ops import grow, grow_plan, grow_runner, spawn, world_depth
from ...ops.model_files import models_for
from ...world import images
from ..commands import AddSceneCommand, ConnectCommand, UpdateSceneCommand
from ...base.errors import UnrollError
from ...grid_view import Pending
from ..jobs import JobManager
from ..wording import failure
from ...world.model import ImageRef, WorldError
from ...restoration.restore import get_restorer, lineage_settings, resolve_backend
from ...ops.preview import preview_job
from ...warp import WarpParameterError

PREVIEW_WIDTH = 1024
log = logging.getLogger(__name__)
GROW_WORKERS = "grow/workers"   # the user's setting: spawns at once (0: automatic)


def grow_workers(backend: str) -> int:
    """Spawns a grow runs at once: the setting, else as many as cores (one for diffusion)."""
    asked = QSettings("Unroll", "Unroll").value(GROW_WORKERS, 0, int)
    return asked if asked and asked > 0 else \
        grow_runner.default_workers(resolve_backend(backend))


class SpawnController(QObject):
    previewReady = Signal(str, object)   # scene id, the distorted panorama
    previewEnded = Signal()              # show the scene itself again
    candidateChanged = Signal(str)       # a re-run finished or was kept / dropped
    message = Signal(str)

    def __init__(self, session, jobs: JobManager, previews: JobManager, values, dialogs,
                 parent=None):
        """`values()` gives the spawn panel's current `SpawnValues`."""
        super().__init__(parent)
        self.session, self.jobs, self.previews = session, jobs, previews
        self.values, self.dialogs = values, dialogs
        self.candidates: dict[str, tuple] = {}   # scene id → (image, keep it: a callable)
        self.current: str | None = None          # the scene the preview warps
        self._preview_job: int | None = None
        self._preview_timer = QTimer(self)
        self._preview_timer.setSingleShot(True)
        self._preview_timer.setInterval(40)
        self._preview_timer.timeout.connect(self._run_preview)
        session.worldReplaced.connect(lambda _: self.candidates.clear())

    @property
    def world(self):
        return self.session.world

    def _settings(self, values):
        settings = values.settings
        return replace(settings, prompt=settings.prompt or self.world.prompt)

    # -- spawning ----------------------------------------------------------------------------
    def spawn_selected(self, sid: str | None):
        """Spawn from `sid` in the panel's direction and step."""
        if not sid:
            self.dialogs.error("Spawn", "Select the scene to spawn from first.")
            return None
        values = self.values()
        return self.spawn(sid, values.yaw, values.step, None)

    def spawn_towards(self, parent: str, yaw: float, cells: float, cell) -> None:
        """A grid gesture: `cells` grid spacings towards `yaw` (the panel's step each, while
        the world has no spacing yet)."""
        self.spawn(parent, yaw, self.cell_step() * cells, cell)

    def cell_step(self) -> float:
        """The world distance of one grid cell: the world's spacing, else the panel's step
        (which the first grid spawn makes the spacing)."""
        spacing = self.world.grid_spacing
        return spacing if spacing is not None else self.values().step

    def spawn(self, parent_id: str, yaw: float, step: float, cell=None):
        parent = self.world.scenes.get(parent_id)
        if parent is None or parent.panorama is None:
            return None
        values = self.values()
        try:
            request = spawn.SpawnRequest.asked(
                self.world, parent, round(yaw % 360.0, 3), step, values.proxy,
                values.camera_height, settings=self._settings(values),
                cell=tuple(cell) if cell is not None else None, sources=values.sources)
        except WarpParameterError as exc:
            self.dialogs.error("Spawn", failure(exc))
            return None
        request = replace(request, step=round(request.step, 4))
        job = self._prepared(request)
        if job is None:
            return None
        # Pixels are decoded in the worker where they are not in memory yet.
        pending = None if job.replaces else Pending(
            parent_id, request.yaw, step / max(self.cell_step(), 1e-6), job.request.cell)
        what = f"new version of “{self.world.scene(job.replaces).title}”" if job.replaces else \
            f"yaw {request.yaw:.0f}°, step {request.step:.2f}"
        fused = f", fused from {1 + len(job.others)} scenes" if job.others else ""
        snapshot = self.world.copy_structure()

        def run(progress, cancel):   # the new scene's depth checked in the worker too
            result = job.run(progress, cancel)
            new = [] if result.replaces else [spawn.make_spawned_scene(snapshot, result)]
            return result, checks_by_place(snapshot, new, cancel)

        return self.jobs.submit(f"Spawn from {parent.title} → {what}{fused}", run,
                                kind="spawn", on_done=self._spawned, pending=pending)

    def _prepared(self, request: spawn.SpawnRequest):
        """The job for a request; a place that holds a scene asks before a new version."""
        try:
            try:
                return spawn.prepare_spawn(self.world, request)
            except spawn.PlaceTaken as exc:
                if not self.dialogs.confirm("Spawn", f"{failure(exc)}\n\n"
                                            "Make a new version of that scene?"):
                    return None
                return spawn.prepare_spawn(self.world, replace(request, replace=True))
        except WorldError as exc:
            self.dialogs.error("Spawn", failure(exc))
            return None

    def _spawned(self, done: tuple[spawn.SpawnResult, dict]) -> None:
        result, checks = done
        if result.replaces is not None:
            replaced = spawn.replacement(self.world, result)
            if replaced is not None:
                self._push_version(*replaced, "New version of")
            return
        placed = spawn.place_spawn(self.world, result)
        if placed is not None:  # else the parent was deleted meanwhile
            scene, pairs = with_check(*placed, checks)
            self.session.push(AddSceneCommand(self.world, scene, pairs, f"Spawn {scene.title}"))

    def _push_version(self, sid: str, changes: dict, pairs, text: str) -> None:
        """A scene's new version (and links to its sources) as one undo step."""
        stack = self.session.undo_stack
        stack.beginMacro(f"{text} {self.world.scene(sid).title}")
        try:
            self.session.push(UpdateSceneCommand(self.world, sid, text, **changes))
            for a, b in {tuple(sorted(p)) for p in pairs}:
                self.session.push(ConnectCommand(self.world, a, b))
        finally:
            stack.endMacro()

    # -- growing -----------------------------------------------------------------------------
    def grow_dialog(self, sid: str | None) -> None:
        if not sid:
            self.dialogs.error("Grow", "Select the scene to grow around first.")
            return
        settings = QSettings("Unroll", "Unroll")
        automatic = grow_runner.default_workers(resolve_backend(self.values().settings.backend))
        answer = self.dialogs.grow(1, settings.value(GROW_WORKERS, 0, int), automatic)
        if answer:
            rings, workers = answer
            settings.setValue(GROW_WORKERS, workers)
            self.grow(sid, rings)

    def grow(self, sid: str, rings: int):
        """Spawn every missing cell within `rings` moves, side by side (`grow_workers`), in
        one job and one undo step; each cell in flight shows as a placeholder. Cancelled,
        the scenes it finished are kept (one undo step too)."""
        try:
            planned = len(grow.plan_grow(self.world, sid, rings))
        except Exception as exc:  # noqa: BLE001 — e.g. an off-grid centre
            self.dialogs.error("Grow", failure(exc))
            return None
        if not planned:
            self.message.emit("Nothing to grow: those cells are filled")
            return None
        values = self.values()
        # `auto` is decided per parent as the grow goes (check_spawn keeps it without one).
        step, geometry = spawn.check_spawn(
            self.cell_step(), values.proxy, values.camera_height, self.world,
            None if values.proxy == "auto" else self.world.scene(sid))
        settings = self._settings(values)
        try:
            schedule = grow_plan.GrowSchedule(self.world.copy_structure(), sid, rings, step,
                                              geometry.proxy, geometry.camera_height,
                                              settings, values.sources)
        except UnrollError as exc:
            self.dialogs.error("Grow", failure(exc))
            return None
        workers = grow_workers(settings.backend)
        grown: list = []   # filled in the job's thread; read here once the job has ended

        def run(progress, cancel):
            if workers > 1:
                schedule.models = models_for(settings)
            executor = grow_runner.executor_for(workers, cancel=cancel)

            def tell(p):   # (each scene's depth is checked in the worker that made it)
                progress(p.settled, p.total, [Pending("", 0.0, 1.0, c, "Growing…")
                                              for c in p.in_flight])
            return grown, grow_runner.run_grow(schedule, executor, grown.append, tell, cancel)

        def kept() -> None:
            if grown:
                self._place_grown(grown)
                self.message.emit(f"Grow cancelled: the {len(grown)} scene(s) it finished "
                                  f"are kept (Undo removes them)")

        return self.jobs.submit(f"Grow {rings} ring(s) around {self.world.scene(sid).title} "
                                f"({planned} scenes)", run, kind="grow", on_done=self._grown,
                                on_cancel=kept)

    def _grown(self, done) -> None:
        grown, report = done
        self._place_grown(grown)
        if report.failed:
            cell, why = report.failed[0]
            more = f" (and {len(report.failed) - 1} more)" if len(report.failed) > 1 else ""
            self.message.emit(f"The cell at {cell[0]}, {cell[1]} could not be grown{more}: "
                              f"{why}")

    def _place_grown(self, grown: list) -> None:
        """The grown scenes placed in the world, in the plan's order, as one undo step."""
        stack = self.session.undo_stack
        stack.beginMacro(f"Grow {len(grown)} scenes")
        try:
            for g in grown:
                placed = g.placed(self.world)  # None where the grid changed while it ran
                if placed is not None:
                    scene, pairs = placed
                    self.session.push(AddSceneCommand(self.world, scene, pairs,
                                                      f"Spawn {scene.title}"))
        finally:
            stack.endMacro()

    # -- re-running restoration --------------------------------------------------------------
    def rerun_restoration(self, sid: str):
        scene = self.world.scenes.get(sid)
        if scene is None or scene.distorted is None or scene.stretch is None:
            return None
        settings = self._settings(self.values())
        distorted, stretch, holes = scene.distorted, scene.stretch, scene.holes
        backend = resolve_backend(settings.backend)

        def run(progress, cancel):
            image = get_restorer(backend).restore(
                distorted.get(), stretch.get(), settings, progress, cancel,
                holes=holes.get() if holes is not None else None)
            return image, lineage_settings(backend, settings)

        def keep(image, recorded):
            scene = self.world.scene(sid)
            lineage = replace(scene.lineage, backend=backend, settings=recorded,
                              seed=settings.seed)
            self.session.push(UpdateSceneCommand(self.world, sid, "Keep new restoration",
                                                 panorama=ImageRef(image),
                                                 thumbnail=ImageRef(images.thumbnail(image)),
                                                 lineage=lineage))

        return self.jobs.submit(f"Restore {scene.title} again ({backend})", run, kind="restore",
                                on_done=lambda done: self._candidate(sid, done[0],
                                                                     lambda: keep(*done)))

    def reheal(self, sid: str):
        """Rebuild a scene from every scene around it (fusion) as a candidate version."""
        values = self.values()
        scene = self.world.scenes.get(sid)
        original = scene is not None and spawn.is_original(scene)
        if original and not self.dialogs.confirm(
                "Re-heal an original panorama",
                f"{scene.title} is an original panorama, not a synthesis. Re-healing it "
                "makes a new version synthesised from its neighbours, which may be blurrier "
                "or shifted; the original stays as the previous version. Re-heal it anyway?"):
            return None
        try:
            request = spawn.reheal_request(self.world, sid, self._settings(values),
                                           values.proxy, values.camera_height, original)
            job = spawn.prepare_spawn(self.world, request)
        except UnrollError as exc:  # no such scene, nothing around it, a bad proxy
            self.dialogs.error("Re-heal from neighbours", failure(exc))
            return None

        def keep(result):
            replaced = spawn.replacement(self.world, result)
            if replaced is not None:
                self._push_version(*replaced, "Re-heal")

        return self.jobs.submit(
            f"Re-heal {self.world.scene(sid).title} from {1 + len(job.others)} scene(s)",
            job.run, kind="restore",
            on_done=lambda result: self._candidate(sid, result.panorama, lambda: keep(result)))

    def _candidate(self, sid, image, keep) -> None:
        if sid in self.world.scenes:
            self.candidates[sid] = (image, keep)
            self.candidateChanged.emit(sid)

    def candidate(self, sid: str) -> np.ndarray | None:
        return self.candidates[sid][0] if sid in self.candidates else None

    def keep_version(self, sid: str, keep_new: bool) -> None:
        candidate = self.candidates.pop(sid, None)
        if candidate is None or sid not in self.world.scenes:
            return
        if keep_new:
            candidate[1]()
        self.candidateChanged.emit(sid)

    # -- live preview of the warp ------------------------------------------------------------
    def set_current(self, sid: str | None) -> None:
        self.current = sid
        self.schedule_preview()

    def preview_toggled(self, on: bool) -> None:
        if on:
            self.schedule_preview()
        else:
            self.previews.cancel_all()
            self._preview_job = None
            self.previewEnded.emit()

    def schedule_preview(self) -> None:
        if self.values().preview:
            self._preview_timer.start()

    def _run_preview(self) -> None:
        sid, values = self.current, self.values()
        scene = self.world.scenes.get(sid) if sid else None
        if scene is None or scene.panorama is None or not values.preview:
            return
        try:
            run = preview_job(self.world, spawn.SpawnRequest.asked(
                self.world, scene, values.yaw, values.step, values.proxy, values.camera_height,
                sources=values.sources), PREVIEW_WIDTH)
        except UnrollError:  # nothing to preview with these values
            return
        self.previews.cancel_all()
        job = self.previews.submit(
            "preview", run, on_done=lambda image: self._preview_done(job.id, sid, image))
        self._preview_job = job.id

    def _preview_done(self, job_id: int, sid: str, image) -> None:
        if job_id == self._preview_job and self.values().preview:
            self.previewReady.emit(sid, image)
        self.previews.clear_ended()


def checks_by_place(snapshot, scenes: list, cancel=None, progress=None) -> dict:
    """The depth checks of new scenes (`world_depth.measure_new`) by where they stand: the
    scene the editor places there may get another id than in the snapshot."""
    try:
        measured = world_depth.measure_new(snapshot, scenes, cancel, progress)
    except (UnrollError, OSError) as exc:   # a neighbour's depth unreadable: the spawn stands
        log.warning("cannot check the new scenes' depth: %s", exc)
        return {}
    return {s.position: measured[s.id] for s in scenes if s.id in measured}


def with_check(scene, pairs, checks: dict):
    """A placed scene with the check of its depth measured in the worker (`checks_by_place`)
    in its lineage, when one was made for its place."""
    check = checks.get(scene.position)
    if check is None:
        return scene, pairs
    return replace(scene, lineage=world_depth.checked(scene.lineage, check)), pairs

