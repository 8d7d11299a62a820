"""Background jobs: snapshot in, result out, progress/failure/cancel as Qt signals.

A job is a function `fn(progress, cancel) -> result` that touches no Qt object
and no live model: it gets what it needs up front (frozen requests, pixel
arrays). It runs on a worker thread; `progress(done, total)` and the outcome
come back to the GUI thread as signals. Every job ends in exactly one of
finished, failed or cancelled. What to do with the result travels with the job:
`submit(..., on_done=...)` is called on the GUI thread with it (napari's
`thread_worker(...).returned.connect` in spirit); an `on_done` that raises turns
the job into a failed one, so the error is shown like any other. Cancel is cooperative: queued jobs are dropped,
running ones see `cancel()` turn true and stop at their next check; `on_cancel`, when given,
is called on the GUI thread once a cancelled job has stopped (a grow keeps the scenes it
finished). Jobs are `scoped` to the world they were started in (`scope`, set by the
session): when another world opens, `rescope` cancels them and drops their callbacks, so
what a spawn made in one world never lands in the next; world loads, exports and model
downloads are submitted unscoped.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
import traceback
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Callable

from PySide6.QtCore import QObject, Qt, Signal, Slot

from ..restoration.restore import Cancelled

from .wording import failure

log = logging.getLogger(__name__)


class JobState(str, Enum):
    QUEUED = "queued"
    RUNNING = "running"
    FINISHED = "finished"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def ended(self) -> bool:
        return self in (JobState.FINISHED, JobState.FAILED, JobState.CANCELLED)


@dataclass(eq=False)
class Job:
    id: int
    title: str
    kind: str
    fn: Callable
    state: JobState = JobState.QUEUED
    done: int = 0
    total: int = 0
    error: str | None = None
    result: Any = None
    started: float | None = None
    ended_at: float | None = None
    meta: dict = field(default_factory=dict)
    on_done: Callable[[Any], None] | None = None
    on_cancel: Callable[[], None] | None = None
    scope: object = None           # the world it works on (None: none in particular)
    cancel_event: threading.Event = field(default_factory=threading.Event)
    future: Future | None = None

    @property
    def seconds(self) -> float | None:
        if self.started is None:
            return None
        return (self.ended_at or time.perf_counter()) - self.started


class JobManager(QObject):
    jobAdded = Signal(int)
    jobChanged = Signal(int)            # state or progress
    jobFinished = Signal(int, object)   # id, result
    jobFailed = Signal(int, str)
    jobCancelled = Signal(int)
    jobEnded = Signal(int)              # after any of the three above
    _report = Signal(int, str, object)  # from worker threads

    def __init__(self, max_workers: int = 1, parent=None):
        super().__init__(parent)
        self._pool = ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="unroll-job")
        self._ids = itertools.count(1)
        self.jobs: dict[int, Job] = {}
        self.scope: object = None  # the world new scoped jobs belong to
        self._report.connect(self._on_report, Qt.QueuedConnection)

    def submit(self, title: str, fn: Callable, kind: str = "job",
               on_done: Callable[[Any], None] | None = None,
               on_cancel: Callable[[], None] | None = None, scoped: bool = True,
               **meta) -> Job:
        job = Job(next(self._ids), title, kind, fn, meta=meta, on_done=on_done,
                  on_cancel=on_cancel, scope=self.scope if scoped else None)
        self.jobs[job.id] = job
        job.future = self._pool.submit(self._run, job)
        self.jobAdded.emit(job.id)
        return job

    def _run(self, job: Job) -> None:
        # Worker thread: never touch Qt objects here, only emit _report.
        if job.cancel_event.is_set():
            self._report.emit(job.id, "cancelled", None)
            return
        self._report.emit(job.id, "started", time.perf_counter())

        def progress(done, total, in_flight=None):
            # `in_flight`: what a job making many scenes at once is making now (the grid's
            # placeholders for it), as a tuple of `Pending`.
            self._report.emit(job.id, "progress", (int(done), int(total),
                                                   None if in_flight is None else
                                                   tuple(in_flight)))

        try:
            result = job.fn(progress, job.cancel_event.is_set)
        except Cancelled:
            self._report.emit(job.id, "cancelled", None)
        except BaseException as exc:  # noqa: BLE001 — a job's failure must never be silent
            log.error("job %s failed:\n%s", job.title, traceback.format_exc())
            self._report.emit(job.id, "failed", failure(exc))
        else:
            if job.cancel_event.is_set():
                self._report.emit(job.id, "cancelled", None)
            else:
                self._report.emit(job.id, "finished", result)

    @Slot(int, str, object)
    def _on_report(self, job_id: int, what: str, payload) -> None:
        job = self.jobs.get(job_id)
        if job is None or job.state.ended:
            return
        if what == "started":
            job.state, job.started = JobState.RUNNING, payload
        elif what == "progress":
            job.done, job.total, in_flight = payload
            if in_flight is not None:
                job.meta["in_flight"] = in_flight
        else:
            job.ended_at = time.perf_counter()
            if what == "finished":
                job.state, job.result = JobState.FINISHED, payload
                job.done = job.total = max(job.total, 1)
                if job.on_done is not None:
                    try:
                        job.on_done(payload)
                    except Exception as exc:  # noqa: BLE001 — shown as the job's failure
                        log.error("applying %s failed:\n%s", job.title, traceback.format_exc())
                        job.state, job.error = JobState.FAILED, failure(exc)
            elif what == "failed":
                job.state, job.error = JobState.FAILED, payload
            else:
                job.state = JobState.CANCELLED
                if job.on_cancel is not None:  # the job has stopped: what it made is still
                    try:
                        job.on_cancel()
                    except Exception:  # noqa: BLE001 — the job stays cancelled; logged
                        log.error("keeping what %s made failed:\n%s", job.title,
                                  traceback.format_exc())
        self.jobChanged.emit(job_id)
        if job.state == JobState.FINISHED:
            self.jobFinished.emit(job_id, job.result)
        elif job.state == JobState.FAILED:
            self.jobFailed.emit(job_id, job.error)
        elif job.state == JobState.CANCELLED:
            self.jobCancelled.emit(job_id)
        if job.state.ended:
            job.fn = job.on_done = job.on_cancel = None  # drop the snapshot and callbacks
            self.jobEnded.emit(job_id)

    def cancel(self, job_id: int) -> None:
        job = self.jobs.get(job_id)
        if job is None or job.state.ended:
            return
        job.cancel_event.set()
        if job.future is not None and job.future.cancel():
            # Never started: end it here, as the worker will not.
            self._on_report(job_id, "cancelled", None)

    def cancel_all(self) -> None:
        for job_id in list(self.jobs):
            self.cancel(job_id)

    def active(self) -> list[Job]:
        return [j for j in self.jobs.values() if not j.state.ended]

    def scoped_active(self) -> list[Job]:
        """The unfinished jobs working on the current scope's world."""
        return [j for j in self.active() if j.scope is not None and j.scope is self.scope]

    def rescope(self, scope: object) -> list[Job]:
        """Another world is open: cancel the unfinished jobs of any other, dropping what
        they would do with their results; returns them."""
        left = [j for j in self.jobs.values()
                if not j.state.ended and j.scope is not None and j.scope is not scope]
        for job in left:
            job.on_done = job.on_cancel = None
            job.meta["abandoned"] = True
            self.cancel(job.id)
        self.scope = scope
        return left

    def clear_ended(self) -> None:
        for job_id in [j.id for j in self.jobs.values() if j.state.ended]:
            del self.jobs[job_id]

    def shutdown(self, timeout: float = 5.0) -> bool:
        """Cancel everything and wait for the workers; True if they all stopped. Nothing a
        job would do with its result runs after this (the window it would touch is going)."""
        self.cancel_all()
        for job in self.jobs.values():
            job.on_done = job.on_cancel = None
        deadline = time.monotonic() + timeout
        for job in list(self.jobs.values()):
            if job.future is not None:
                try:
                    job.future.exception(timeout=max(0.0, deadline - time.monotonic()))
                except Exception:  # noqa: BLE001 — timeouts and cancellations alike
                    pass
        self._pool.shutdown(wait=False, cancel_futures=True)
        return all(j.future is None or j.future.done() for j in self.jobs.values())
