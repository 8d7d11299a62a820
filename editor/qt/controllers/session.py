"""The world session: the open world, its file, undo stack, autosave and recovery.

Owns what a document-based editor keeps per open file (orange-canvas-core's
`canvasmain` + `schemeedit` split, in one object): the `World`, its `Document`, the
path, the undo stack and the unsaved state; New / Open / Save / Save As / Import /
Export, recent files, autosave into the recovery folder and recovery after a crash.
It asks questions through `dialogs` and tells the window what happened only by
signals: `worldReplaced` when another world is open, `titleChanged` when the
window title should change, `message` for the status bar.
"""

from __future__ import annotations

import logging
import os
import traceback
from pathlib import Path

from PySide6.QtCore import QObject, QSettings, QTimer, Signal
from PySide6.QtGui import QUndoStack

from ...world import images
from ...ops import placing, spawn, worlds
from ..autosave import Autosaver
from ..commands import AddSceneCommand
from ..dialogs import IMAGE_FILTER, WORLD_FILTER
from ...world.document import Document, WorldFileError, WorldLockedError, file_version, save_world
from ..jobs import JobManager
from ..wording import breakable_path, failure, file_stem
from .tour_opener import TourOpener
from ...world.model import World
from ...world.recovery import find_recoverable

log = logging.getLogger(__name__)
AUTOSAVE_SECONDS = int(os.environ.get("UNROLL_AUTOSAVE_SECONDS", "60"))
EDITOR_PROGRAM = "the Unroll editor"
TOUR_SUFFIXES = (".zip", ".json", ".html", ".htm", ".js")


class WorldSession(QObject):
    worldReplaced = Signal(object)   # the new World
    titleChanged = Signal(str)       # "name[*] — Unroll"; the [*] marks unsaved changes
    message = Signal(str)            # a status-bar note

    def __init__(self, dialogs, jobs: JobManager, recovery_folder: Path | None = None,
                 parent=None):
        super().__init__(parent)
        self.dialogs = dialogs
        self.jobs = jobs
        self.undo_stack = QUndoStack(self)
        self.autosaver = Autosaver(recovery_folder, self)
        self.tours = TourOpener(dialogs, self)  # "Open in browser" after an export
        self.world = World()
        self.document: Document | None = None
        self.path: Path | None = None
        self._modified_without_undo = False
        self._recovered_from: Document | None = None
        self._recovered_files: tuple = ()
        self._recovered_original: tuple[Path, int | None] | None = None
        self.closed = False
        self.undo_stack.cleanChanged.connect(self._emit_title)
        self.undo_stack.indexChanged.connect(self._emit_title)
        self.jobs.jobEnded.connect(lambda _: self.autosave())
        self.autosave_timer = QTimer(self)
        self.autosave_timer.setInterval(AUTOSAVE_SECONDS * 1000)
        self.autosave_timer.timeout.connect(self.autosave)
        self.autosave_timer.start()

    # -- state -------------------------------------------------------------------------------
    def set_world(self, world: World, document: Document | None = None,
                  path: Path | None = None, modified: bool = False) -> None:
        old = self.document
        self.jobs.rescope(world)  # what runs on the last world stops and lands nowhere
        self.world, self.document = world, document
        self.path = Path(document.path) if document else (Path(path) if path else None)
        self.undo_stack.clear()
        if old is not None and old is not document:
            old.close()
        self.autosaver.reset()
        self._modified_without_undo = modified
        if self.path:
            add_recent(self.path)
        self.worldReplaced.emit(world)
        self._emit_title()

    def is_modified(self) -> bool:
        return not self.undo_stack.isClean() or self._modified_without_undo

    @property
    def read_only(self) -> bool:
        return self.document is not None and self.document.read_only

    def title(self) -> str:
        name = self.path.name if self.path else f"{self.world.title} (not saved)"
        return f"{name}{' [read-only]' if self.read_only else ''}[*] — Unroll"

    def _emit_title(self, *_) -> None:
        self.titleChanged.emit(self.title())

    def push(self, command) -> bool:
        """Apply an undo command; a refused edit is reported, never fatal."""
        try:
            self.undo_stack.push(command)
        except Exception as exc:  # noqa: BLE001 — e.g. a WorldError from the model
            self.dialogs.error("Cannot do that", failure(exc))
            return False
        return True

    # -- new worlds --------------------------------------------------------------------------
    def may_leave(self) -> bool:
        """Before another world opens: stop this one's running jobs (asked) and ask about
        unsaved changes; False if the user cancelled either."""
        running = self.jobs.scoped_active()
        if running and not self.dialogs.confirm(
                "Jobs are running",
                f"{len(running)} job(s) are still working on this world ({running[0].title}"
                f"{' …' if len(running) > 1 else ''}). Stop them and open another world? "
                "What they have not finished is not added."):
            return False
        return self.maybe_save()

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
        if not self.may_leave():
            return None
        return self.jobs.submit("Render the demo world", lambda p, c: worlds.demo_world(width),
                                kind="world", on_done=self._replace_with_new, scoped=False)

    def _replace_with_new(self, world: World) -> None:
        self.set_world(world, modified=True)

    def new_from_image_dialog(self) -> None:
        # Unsaved changes are asked about first: a question after the picker reads as if
        # the chosen file were at stake.
        if not self.may_leave():
            return
        path = self.dialogs.open_path("New world from a panorama", IMAGE_FILTER)
        if path:
            self.new_from_image(path)

    def new_from_image(self, path) -> bool:
        try:
            self.set_world(worlds.world_from_image(path), modified=True)
        except images.ImageLoadError as exc:
            self.dialogs.error("Cannot use this image", failure(exc))
            return False
        return True

    def new_from_prompt(self, prompt: str, folder, settings, width: int = 1024):
        if not self.may_leave():
            return None

        def run(progress, cancel):
            return worlds.world_from_prompt(prompt, folder, width, settings, None, progress,
                                           cancel)

        return self.jobs.submit(f"Generate “{prompt[:30]}”", run, kind="world",
                                on_done=self._replace_with_new, scoped=False)

    # -- files -------------------------------------------------------------------------------
    def open_dialog(self) -> None:
        if not self.may_leave():
            return
        path = self.dialogs.open_path("Open world", WORLD_FILTER)
        if path:
            self.open(path, asked=True)

    def open(self, path, asked: bool = False) -> bool:
        """Open a world file; `asked`: the unsaved changes were already asked about."""
        if not asked and not self.may_leave():
            return False
        try:
            try:
                world, doc = self._open_locked(Path(path))
            except WorldLockedError as exc:
                # Open elsewhere: show it, but never write over the other writer's work.
                world, doc = Document.open(path, read_only=True)
                doc.locking, doc.program = True, EDITOR_PROGRAM  # Save As takes the new lock
                self.dialogs.error("Opened read-only", f"{failure(exc)}\n\nIt is open read-only "
                                   "here; Save As keeps your changes in another file.")
        except WorldFileError as exc:
            self.dialogs.error("Cannot open world", failure(exc))
            return False
        self.set_world(world, doc, modified=bool(doc.left_grid))
        if doc.left_grid:
            self._say_left_grid(world, doc.left_grid)
        return True

    def _say_left_grid(self, world: World, left: list[str]) -> None:
        """Once, as an old world opens: which scenes its one grid spacing took off the grid
        (saving keeps it so, and it is not said again)."""
        titles = [f"“{world.scene(sid).title}”" for sid in left]
        named = ", ".join(titles[:5]) + (f" and {len(titles) - 5} more" if len(titles) > 5
                                         else "")
        self.dialogs.information(
            "One grid spacing", f"This world now has one grid spacing, "
            f"{world.grid_spacing:g}: neighbouring cells stand that far apart. "
            f"{named} {'stand' if len(titles) > 1 else 'stands'} at other distances, so "
            f"{'they are' if len(titles) > 1 else 'it is'} shown off-grid, where "
            f"{'they stand' if len(titles) > 1 else 'it stands'}. Save to keep it so.")

    def _open_locked(self, path: Path):
        """Open holding the writer lock; reopening our own file hands our lock over."""
        mine = self.document
        if mine is not None and mine.lock is not None and path.exists() \
                and os.path.samefile(mine.path, path):
            world, doc = Document.open(path)
            doc.lock, mine.lock = mine.lock, None
            doc.locking, doc.program = True, EDITOR_PROGRAM
            return world, doc
        return Document.open(path, lock=True, timeout=0, program=EDITOR_PROGRAM)

    def save(self) -> bool:
        if self.path is None or self.read_only:
            return self.save_as_dialog()
        return self.save_to(self.path)

    def save_as_dialog(self) -> bool:
        path = self.dialogs.save_path("Save world as", WORLD_FILTER,
                                      f"{file_stem(self.world.title)}.world")
        if not path:
            return False
        if not path.endswith(".world"):
            path += ".world"
        return self.save_to(Path(path))

    def save_to(self, path: Path) -> bool:
        """Save (incrementally into the open file, or as a new one); on failure the work
        stays open and the file on disk is unchanged."""
        if not self._may_replace(path):
            return self.save_as_dialog()
        try:
            self.document = save_world(self.world, path, self.document, lock=True,
                                       program=EDITOR_PROGRAM, timeout=0)
        except Exception as exc:  # noqa: BLE001 — OSError, WorldFileError, a full disk: report
            log.error("save failed: %s", traceback.format_exc())
            self.dialogs.error("Save failed", f"{path}: {failure(exc)}\n\nYour work is still open and "
                               "the file on disk is unchanged.")
            return False
        self.path = path
        self._recovered_original = None
        self._modified_without_undo = False
        self.undo_stack.setClean()
        self.autosaver.reset()
        add_recent(path)
        self._emit_title()
        self.message.emit(f"Saved {path}")
        return True

    def _may_replace(self, path: Path) -> bool:
        """Recovered work going back to its file: if another program changed that file
        after our last save, replacing it would lose those changes, so ask first."""
        if self._recovered_original is None:
            return True
        original, version = self._recovered_original
        if not (path.exists() and original.exists() and os.path.samefile(path, original)):
            return True
        if version is None or file_version(path) == version:
            return True
        return self.dialogs.confirm(
            "The file changed since", f"{path} was changed by another program after your "
            "last save. Replace it with the recovered work? (Its other changes would be "
            "lost; No saves the recovered work under another name.)")

    # -- import and export -------------------------------------------------------------------
    def export_dialog(self, fmt: str, as_zip: bool = False) -> None:
        from ...tours import MODEL_FORMATS
        if fmt in MODEL_FORMATS:
            kind = "glTF binary (*.glb)" if fmt == "glb" else "PLY points (*.ply)"
            path = self.dialogs.save_path(f"Export {fmt}", kind,
                                          f"{file_stem(self.world.title)}.{fmt}")
        else:
            path = self.dialogs.save_path(f"Export {fmt} bundle", "Zip archives (*.zip)"
                                          if as_zip else "Folders (*)",
                                          file_stem(self.world.title))
        if path:
            self.export(Path(path), fmt, as_zip)

    def export(self, out: Path, fmt: str = "web", as_zip: bool = False):
        """Export in a job (scene by scene, with progress, cancellable)."""
        from ...tours import MODEL_FORMATS, MeshOptions, export_world
        if not self.world.scenes:
            self.dialogs.error("Export", "The world has no scenes.")
            return None
        options = MeshOptions()
        missing = [s.title for s in self.world.scenes.values() if s.depth is None]
        if fmt in MODEL_FORMATS and missing:
            proxies = self.dialogs.surface_proxies(fmt, missing, len(self.world.scenes))
            if proxies is None:
                return None
            options = MeshOptions(proxies=proxies)
        snapshot = self.world.copy_structure()

        def run(progress, cancel):
            return export_world(snapshot, out, fmt, as_zip, None, progress, cancel,
                                mesh_options=options)

        def done(path):
            self.message.emit(f"Exported {path}")
            if fmt not in MODEL_FORMATS:
                self.tours.offer(Path(path), fmt)

        return self.jobs.submit(f"Export {fmt}{' .zip' if as_zip else ''} to {Path(out).name}",
                                run, kind="export", on_done=done, scoped=False)

    def import_tour_dialog(self) -> None:
        if not self.may_leave():
            return
        path = self.dialogs.open_path("Import tour", "Tours (*.json *.html *.htm *.js *.zip);;"
                                      "All files (*)")
        if path:
            self.import_tour(path, asked=True)

    def import_tour(self, path, asked: bool = False) -> bool:
        from ...tours import TourImportError, import_tour
        if not asked and not self.may_leave():
            return False
        try:
            world = import_tour(path)
        except (TourImportError, OSError) as exc:
            self.dialogs.error("Cannot import tour", failure(exc))
            return False
        self.set_world(world, modified=True)
        return True

    def import_dialog(self) -> None:
        paths = self.dialogs.open_paths("Import panoramas", IMAGE_FILTER)
        if paths:
            self.import_files(paths, None)

    def import_files(self, paths: list, cell=None) -> list[str]:
        """Add panoramas as new unlinked scenes (one undo step each); a single dropped
        world opens, a single dropped tour is imported. The new scene ids."""
        if len(paths) == 1 and Path(paths[0]).suffix.lower() == ".world":
            self.open(paths[0])
            return []
        if len(paths) == 1 and Path(paths[0]).suffix.lower() in TOUR_SUFFIXES:
            self.import_tour(paths[0])
            return []
        added = []
        for path in paths:
            try:
                pano = images.load_panorama(path)
            except images.ImageLoadError as exc:
                self.dialogs.error("Cannot import", failure(exc))
                continue
            scene, pairs = self._imported(path, pano, cell, placed=len(paths) == 1)
            if self.push(AddSceneCommand(self.world, scene, pairs, f"Import {scene.title}")):
                added.append(scene.id)
        return added

    def _imported(self, path, pano, cell, placed: bool):
        """One panorama dropped on (or added at) an empty grid cell stands at that cell's
        place, linked with its grid neighbours; otherwise it arrives unlinked."""
        title, source = Path(path).stem, f"import:{Path(path).name}"
        encoded = images.source_bytes(path, pano)
        at = placing.cell_position(self.world, cell) if cell is not None and placed else None
        if at is not None and self.world.scene_at(tuple(cell)) is None:
            try:
                return placing.place_known(self.world, pano, at, title, source,
                                           encoded=encoded)
            except spawn.PlaceTaken:
                pass  # someone stands there off-grid: arrive unlinked below the grid
        return worlds.root_scene(self.world, pano, title, source,
                                tuple(cell) if cell is not None else None,
                                encoded=encoded), []

    # -- autosave and recovery ---------------------------------------------------------------
    def autosave(self) -> None:
        """Write unsaved work to this session's recovery file (in the background)."""
        if self.closed or not self.is_modified():
            return
        marker = (self.undo_stack.index(), len(self.world.scenes), id(self.world))
        self.autosaver.request(self.world, self.document, self.path, marker)

    def wait_for_autosave(self, timeout: float = 30.0) -> None:
        self.autosaver.wait(timeout)

    def offer_recovery(self) -> bool:
        """At start: offer the newest recovery file left by a crash. True if recovered."""
        slot = self.autosaver.slot
        found = find_recoverable(slot.folder, exclude=slot.world_path)
        if not found:
            return False
        rec = found[0]
        where = breakable_path(rec.original) if rec.original else "a world that was never saved"
        if not self.dialogs.confirm("Recover unsaved work?",
                                    f"Unroll did not close properly. Recover the unsaved "
                                    f"changes to {where} (“{rec.title}”)?"):
            for r in found:
                _remove(r.world, r.note)
            return False
        try:
            world, doc = Document.open(rec.world)
        except WorldFileError as exc:
            self.dialogs.error("Cannot recover", failure(exc))
            return False
        # Keep working from the recovered copy; saving writes to the original path.
        self.set_world(world, None, Path(rec.original) if rec.original else None, modified=True)
        self._recovered_from = doc  # the recovered images load from it until saved elsewhere
        if rec.original:
            self._recovered_original = (Path(rec.original), rec.original_version)
        for r in found[1:]:
            _remove(r.world, r.note)
        _remove(None, rec.note)
        self._recovered_files = (rec.world,)
        return True

    def shutdown(self) -> None:
        """Closing: stop autosaving, drop the recovery file, release the world file."""
        self.closed = True
        # The stack's destructor clears it, telling views already gone (the window's
        # widgets go first): from here on it tells nobody.
        self.undo_stack.blockSignals(True)
        self.tours.shutdown()
        self.autosave_timer.stop()
        self.autosaver.shutdown()
        if self._recovered_from is not None:
            self._recovered_from.close()
            for f in self._recovered_files:
                _remove(f, None)
        if self.document is not None:
            self.document.close()


def recent_files() -> list[str]:
    return QSettings("Unroll", "Unroll").value("recent", [], list)


def add_recent(path: Path) -> None:
    settings = QSettings("Unroll", "Unroll")
    recent = [p for p in settings.value("recent", [], list) if p != str(path)]
    settings.setValue("recent", [str(path)] + recent[:9])


def _remove(world: Path | None, note: Path | None) -> None:
    for p in (world, note):
        if p is not None:
            for q in (p, p.with_name(p.name + "-journal")):
                try:
                    q.unlink()
                except FileNotFoundError:
                    pass
