"""Running a grow's spawns side by side (no Qt here): here in this process, in worker
processes on this machine, or as Ray tasks (`editor.ops.grow_ray`).

The owner of the world alone writes it: `run_grow` hands each ready cell's `SpawnTask` to
an executor, takes the results as they come, and gives them to `on_grown` in the plan's
order (the CLI places and saves each; the editor collects them). A task that fails is
tried once more, then reported with its cell while the rest go on; a cancel (or Ctrl+C)
stops every task in flight.
"""

from __future__ import annotations

import os
import sys
import signal
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Callable, Protocol

from ..restoration.restore import Cancelled, check_cancel
from .grow import Grown, cell_label
from .grow_plan import Cell, GrowSchedule, SpawnTask, run_task

RETRIES = 1   # a failed task is tried once more before it is reported


def default_workers(backend: str) -> int:
    """As many spawns at once as cores; one for diffusion (one GPU, or all the cores)."""
    return 1 if backend == "diffusion" else max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class GrowProgress:
    done: int                     # scenes finished (placed or waiting for an earlier one)
    total: int                    # cells in the plan
    in_flight: tuple[Cell, ...]   # running now
    seconds: float | None         # the last finished scene's wall time in its worker
    settled: int = 0              # done, skipped or failed


@dataclass
class GrowReport:
    planned: int
    made: int = 0
    failed: list[tuple[Cell, str]] = field(default_factory=list)   # (cell, why) each
    blocked: list[str] = field(default_factory=list)

    def failures(self) -> list[str]:
        return [f"{cell_label(c)}: {why}" for c, why in self.failed]


class Executor(Protocol):
    workers: int
    runs_here: bool   # in this process: a task runs as it is submitted

    def submit(self, task: SpawnTask) -> Future: ...
    def cancel_all(self) -> None: ...
    def close(self) -> None: ...


class InlineExecutor:
    """One task at a time, in this process (the cancel reaches inside the spawn)."""

    workers = 1
    runs_here = True

    def __init__(self, task_fn: Callable = run_task, cancel=None, spawn_progress=None):
        self.task_fn, self.cancel, self.spawn_progress = task_fn, cancel, spawn_progress

    def submit(self, task: SpawnTask) -> Future:
        future: Future = Future()
        try:
            if self.task_fn is run_task:
                future.set_result(task.run(self.spawn_progress, self.cancel))
            else:
                future.set_result(self.task_fn(task))
        except Cancelled:
            raise
        except Exception as exc:  # noqa: BLE001 — the runner retries, then reports it
            future.set_exception(exc)
        return future

    def cancel_all(self) -> None:
        pass

    def close(self) -> None:
        pass


def _worker_started(threads: int) -> None:
    # Ctrl+C is the owner's to handle: it stops the workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ["UNROLL_THREADS"] = str(threads)   # onnxruntime's (onnx_session)
    import cv2
    cv2.setNumThreads(threads)


class ProcessExecutor:
    """`workers` processes on this machine (spawned: safe beside Qt's threads), the cores
    shared among them; a pool a worker's crash broke is made again."""

    runs_here = False

    def __init__(self, workers: int, task_fn: Callable = run_task):
        self.workers, self.task_fn = workers, task_fn
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        import multiprocessing
        threads = max(1, (os.cpu_count() or 1) // self.workers)
        return ProcessPoolExecutor(self.workers, multiprocessing.get_context("spawn"),
                                   initializer=_worker_started, initargs=(threads,))

    def submit(self, task: SpawnTask) -> Future:
        try:
            return self._pool.submit(self.task_fn, task)
        except BrokenProcessPool:
            _let_go(self._pool)
            self._pool = self._new_pool()
            return self._pool.submit(self.task_fn, task)

    def cancel_all(self) -> None:
        """Drop the queued tasks and end the running ones (their work is lost anyway)."""
        _let_go(self._pool)

    def close(self) -> None:
        if getattr(self._pool, "_broken", False):   # a crashed worker's: nothing to wait for
            _let_go(self._pool)
        else:
            self._pool.shutdown(wait=True)


def _let_go(pool: ProcessPoolExecutor) -> None:
    """End a pool now: its queued tasks dropped, its workers ended (what they were making is
    lost anyway). Before Python 3.11.5 (Debian 12 has 3.11.2) a task being written to the
    workers' pipe when they end blocks its feeder thread for good, and the interpreter then
    hangs at exit (CPython gh-94777); with the pipe's reading end closed here, as the fixed
    versions do themselves, the write fails instead. The queue and the workers are taken
    before shutdown, which lets go of them; the workers are listed after it, when no more
    can start (a pool starts them as tasks come)."""
    reader = getattr(getattr(pool, "_call_queue", None), "_reader", None)
    workers = getattr(pool, "_processes", None) or {}
    processes = list(workers.values())   # (one C call: the manager thread waits)
    pool.shutdown(wait=False, cancel_futures=True)
    if reader is not None and sys.version_info < (3, 11, 5) and not reader.closed:
        reader.close()   # (the fixed versions close it themselves: not twice)
    processes += [p for p in list(workers.values()) if p not in processes]
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(5)


def executor_for(workers: int, ray: str | None = None, task_fn: Callable = run_task,
                 cancel=None, spawn_progress=None, settings=None) -> Executor:
    """Ray tasks on `ray` (an address, or "local"), else `workers` processes here, else
    (one worker) this process."""
    if ray is not None:
        from . import grow_ray
        return grow_ray.RayExecutor(ray, workers, task_fn, settings)
    if workers > 1:
        return ProcessExecutor(workers, task_fn)
    return InlineExecutor(task_fn, cancel, spawn_progress)


def run_grow(schedule: GrowSchedule, executor: Executor, on_grown: Callable[[Grown], None],
             progress: Callable[[GrowProgress], None] | None = None, cancel=None,
             retries: int = RETRIES) -> GrowReport:
    """Run every cell of `schedule` on `executor`, at most its `workers` at once; each
    finished scene goes to `on_grown` in the plan's order. Cancelled (or KeyboardInterrupt)
    stops every task in flight and propagates; what `on_grown` had stays had."""
    report = GrowReport(schedule.total, blocked=schedule.blocked)
    queue: list[SpawnTask] = []
    in_flight: dict[Future, tuple[SpawnTask, int]] = {}
    done, seconds = 0, None

    def tell() -> None:
        if progress is not None:
            progress(GrowProgress(done, schedule.total, tuple(t.cell for t, _ in
                                                              in_flight.values()),
                                  seconds, schedule.settled_count))

    def refill() -> None:
        queue.extend(schedule.ready())
        started = bool(queue) and len(in_flight) < executor.workers
        while queue and len(in_flight) < executor.workers:
            task = queue.pop(0)
            in_flight[executor.submit(task)] = (task, 0)
        if started:
            tell()

    try:
        while True:
            check_cancel(cancel)
            refill()
            if not in_flight:
                break
            finished, _ = wait(list(in_flight), timeout=0.2, return_when=FIRST_COMPLETED)
            for future in sorted(finished, key=lambda f: schedule.order[in_flight[f][0].cell]):
                task, attempt = in_flight.pop(future)
                try:
                    result = future.result()
                except Cancelled:
                    raise
                except Exception as exc:  # noqa: BLE001 — tried again, then reported
                    if attempt < retries:
                        in_flight[executor.submit(task)] = (task, attempt + 1)
                    else:
                        report.failed.append((task.cell, _why(exc)))
                        schedule.failed(task.cell)
                    continue
                schedule.finished(task.cell, result)
                done, seconds = done + 1, result.seconds
            if not executor.runs_here:
                refill()   # the freed workers start before this process places and saves
            for grown in schedule.placeable():
                on_grown(grown)
                report.made += 1
            if finished:
                tell()
    except BaseException:
        executor.cancel_all()
        raise
    finally:
        executor.close()
    return report


def _why(exc: BaseException) -> str:
    if isinstance(exc, BrokenProcessPool):
        return "its worker process ended abruptly (out of memory?)"
    exc = getattr(exc, "cause", None) or exc   # a Ray task's error: what the task raised
    return str(exc) or type(exc).__name__

