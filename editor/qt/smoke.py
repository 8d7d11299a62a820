"""`unroll --smoke-test OUT.png`: the real window, end to end, offscreen.

Builds the editor on the demo world, spawns one scene through the job system, saves,
reopens, and writes a screenshot; exit status 0 only if every step worked. Used by a
new user to check an install, and by the tests.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

MIN_SIZE = (1280, 800)


class _Answers:
    """Dialogs that never block: errors are collected, questions get safe answers."""

    def __init__(self):
        self.errors: list[str] = []

    def error(self, title, text):
        self.errors.append(f"{title}: {text}")

    def confirm(self, title, text):
        return False

    def save_discard_cancel(self, text):
        return "discard"

    def __getattr__(self, name):  # file dialogs and prompts: nothing chosen
        return lambda *a, **k: None


def run_smoke_test(out: str, width: int = 1024) -> int:
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from .qt_check import check
    problem = check()  # what a fresh system lacks, named, instead of an ImportError
    if problem:
        print(problem, file=sys.stderr)
        return 1
    from PySide6.QtWidgets import QApplication

    from .app import MainWindow
    app = QApplication.instance() or QApplication(sys.argv[:1])
    answers = _Answers()
    with tempfile.TemporaryDirectory(prefix="unroll-smoke-") as tmp:
        window = MainWindow(dialogs=answers, recovery_folder=Path(tmp) / "recovery")
        window.resize(1400, 900)
        window.show()

        def wait(what: str, timeout: float = 300.0) -> None:
            deadline = time.monotonic() + timeout
            while window.jobs.active():
                app.processEvents()
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{what} did not finish in {timeout:.0f} s")
                time.sleep(0.01)
            app.processEvents()
            if answers.errors:
                raise RuntimeError(f"{what}: {answers.errors[-1]}")

        def step(text: str) -> None:
            print(f"unroll --smoke-test: {text}", file=sys.stderr)

        try:
            window.session.new_demo_world(width)
            wait("rendering the demo world")
            if len(window.world.scenes) != 1:
                raise RuntimeError("the demo world did not open")
            step(f"demo world open ({width}×{width // 2})")
            step(_viewer_path(window.pano))
            job = window.spawner.spawn(window.world.start, 90.0, 0.35)
            wait("the spawn")
            if job is None or job.state.value != "finished" or len(window.world.scenes) != 2:
                raise RuntimeError(f"the spawn did not add a scene ({job and job.error})")
            step(f"spawned {sorted(window.world.scenes)[-1]} in {job.seconds:.1f} s")
            path = Path(tmp) / "smoke.world"
            if not window.session.save_to(path):
                raise RuntimeError(f"saving failed: {answers.errors[-1:]}")
            if not window.session.open(path) or answers.errors \
                    or len(window.world.scenes) != 2 or len(window.world.links) != 2:
                raise RuntimeError(f"reopening {path} did not give the two linked scenes "
                                   f"{answers.errors[-1:]}")
            step(f"saved and reopened {path.name}")
            new = next(s for s in window.world.scenes if s != window.world.start)
            window.grid.select(new, center=True)
            for _ in range(20):
                app.processEvents()
            shot = window.grab()
            if shot.width() < MIN_SIZE[0] or shot.height() < MIN_SIZE[1]:
                raise RuntimeError(f"the window is {shot.width()}×{shot.height()}, smaller "
                                   f"than {MIN_SIZE[0]}×{MIN_SIZE[1]}")
            if not shot.save(str(out)):
                raise RuntimeError(f"{out}: cannot write the screenshot")
            step(f"screenshot {out} ({shot.width()}×{shot.height()})")
        except Exception as exc:  # noqa: BLE001 — any failure is the answer
            print(f"unroll --smoke-test: failed: {exc}", file=sys.stderr)
            return 1
        finally:
            window.close()
            window.deleteLater()
            app.processEvents()
    print(f"unroll --smoke-test: passed, {out}", file=sys.stderr)
    return 0


def _viewer_path(view) -> str:
    """Which path draws the 360° viewer, and why (README, The viewer on the GPU)."""
    from PySide6.QtGui import QGuiApplication

    from . import gpu_view
    name = gpu_view.renderer()
    if view.drawn_by_gpu:
        return f"the viewer draws on the GPU ({name})"
    if name is None:
        return (f"the viewer draws on the CPU (no OpenGL 3.3 context for widgets on Qt's "
                f"{QGuiApplication.platformName()} platform)")
    why = view.gpu_failure or ("UNROLL_VIEWER=cpu"
                               if os.environ.get("UNROLL_VIEWER", "").strip().lower() == "cpu"
                               else "a software renderer; UNROLL_VIEWER=gpu to use it")
    return f"the viewer draws on the CPU ({name}: {why})"
