"""Autosave: unsaved work goes to this session's recovery file, on a worker thread.

The world is snapshotted (scenes, links and immutable image refs) on the GUI
thread; encoding and writing happen in the background — the first time as a
copy of the open world file (SQLite backup, no image decoded) or a new file,
then incrementally — so editing never waits for an autosave. Requests that
arrive while one runs are folded into one more run afterwards.
"""

from __future__ import annotations

import logging
from pathlib import Path

from PySide6.QtCore import QObject
from PySide6.QtWidgets import QApplication

from ..world.document import Document
from .jobs import JobManager
from ..world.model import World
from ..world.recovery import RecoverySlot

log = logging.getLogger(__name__)


class Autosaver(QObject):
    def __init__(self, folder: Path | None = None, parent=None):
        super().__init__(parent)
        self.slot = RecoverySlot(folder)
        self.document: Document | None = None   # the recovery file, once written
        self.jobs = JobManager(max_workers=1, parent=self)
        self.jobs.jobEnded.connect(self._ended)
        self._job: int | None = None
        self._pending: tuple | None = None
        self._saved_marker = None
        self.closed = False

    @property
    def busy(self) -> bool:
        return self._job is not None

    def request(self, world: World, main_document: Document | None, original: Path | None,
                marker) -> None:
        """Autosave `world` unless `marker` (what changed) was saved already."""
        if self.closed or marker == self._saved_marker or not world.scenes:
            return
        if self._job is not None:
            self._pending = (world, main_document, original, marker)
            return
        snapshot = world.copy_structure()
        rec_doc, slot = self.document, self.slot
        original_text = str(original) if original else None
        version = main_document.version if main_document is not None else None

        def run(progress, cancel):
            doc = rec_doc
            if doc is None:
                slot.folder.mkdir(parents=True, exist_ok=True)
                if main_document is not None:
                    doc = main_document.copy_to(snapshot, slot.world_path)
                else:
                    doc = Document.create(snapshot, slot.world_path, back_refs=False)
            else:
                doc.save(snapshot)
            slot.write_note(original_text, snapshot.title, version)
            return doc

        job = self.jobs.submit("autosave", run)
        job.meta["marker"] = marker
        self._job = job.id

    def _ended(self, job_id: int) -> None:
        job = self.jobs.jobs.pop(job_id, None)
        if job is None or job_id != self._job:
            return
        self._job = None
        if job.state.value == "finished":
            self.document = job.result
            self._saved_marker = job.meta["marker"]
        elif job.state.value == "failed":
            log.error("autosave failed: %s", job.error)
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self.request(*pending)

    def wait(self, timeout: float = 30.0) -> None:
        """Block until a running autosave has finished (before discarding or quitting)."""
        job = self.jobs.jobs.get(self._job) if self._job else None
        if job is not None and job.future is not None:
            try:
                job.future.result(timeout=timeout)
            except Exception:  # noqa: BLE001 — its failure is reported by the job
                pass
            QApplication.processEvents()

    def reset(self) -> None:
        """The work was saved (or replaced): forget and delete the recovery file."""
        self.wait()
        self._pending = None
        if self.document is not None:
            self.document.close()
            self.document = None
        self.slot.discard()
        self._saved_marker = None

    def shutdown(self) -> None:
        self.closed = True
        self.wait()
        self.jobs.shutdown()
        self.reset()
