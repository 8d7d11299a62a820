"""The editor's grow runs its spawns side by side in worker processes: every cell in flight
is a placeholder on the grid, and cancelling stops all of them."""

import multiprocessing

import pytest

pytest.importorskip("PySide6")
from PySide6.QtCore import QSettings  # noqa: E402

from editor.qt.controllers.spawning import GROW_WORKERS, grow_workers  # noqa: E402
from editor.qt.jobs import JobState  # noqa: E402
from tests.qt.test_gui import wait_jobs, window  # noqa: E402,F401 — the fixture


def in_flight(w):
    return {key: node for key, node in w.grid.placeholders.items()
            if isinstance(key, tuple)}


def grow_workers_set(n: int):
    """The editor's grow/workers setting at `n` while a test runs (a fixture's body)."""
    settings = QSettings("Unroll", "Unroll")
    settings.setValue(GROW_WORKERS, n)
    yield
    settings.remove(GROW_WORKERS)


@pytest.fixture
def two_workers():
    yield from grow_workers_set(2)


@pytest.fixture
def one_worker():
    yield from grow_workers_set(1)


def test_the_setting_and_its_default():
    assert grow_workers("diffusion") == 1   # one GPU, or every core for one model
    settings = QSettings("Unroll", "Unroll")
    settings.setValue(GROW_WORKERS, 3)
    try:
        assert grow_workers("classical") == 3
    finally:
        settings.remove(GROW_WORKERS)


def test_a_parallel_grow_shows_every_cell_in_flight(qtbot, window, two_workers):  # noqa: F811
    seen = []
    window.jobs.jobChanged.connect(lambda _: seen.append(len(in_flight(window))))
    job = window.spawner.grow("s1", 1)
    qtbot.waitUntil(lambda: len(in_flight(window)) == 2, timeout=30000)
    cells = {key[1] for key in in_flight(window)}
    assert cells <= {(0, -1), (1, 0), (0, 1), (-1, 0)}
    wait_jobs(qtbot, window, 60000)
    assert job.state == JobState.FINISHED and not in_flight(window)
    assert len(window.world.scenes) == 5 and window.undo_stack.count() == 1
    assert max(seen) == 2   # never more than the workers


def test_cancelling_a_parallel_grow_stops_every_worker(qtbot, window, two_workers):  # noqa: F811
    job = window.spawner.grow("s1", 2)
    qtbot.waitUntil(lambda: len(in_flight(window)) == 2, timeout=30000)
    window.jobs.cancel(job.id)
    wait_jobs(qtbot, window, 30000)
    assert job.state == JobState.CANCELLED
    assert set(window.world.scenes) == {"s1"} and not in_flight(window)
    qtbot.waitUntil(lambda: not multiprocessing.active_children(), timeout=10000)


def test_the_grow_dialog_asks_rings_and_spawns_at_once_and_keeps_them(qtbot, window):  # noqa: F811
    from editor.qt.grow_dialog import GrowDialog
    dialog = GrowDialog(1, 0, 2)
    qtbot.addWidget(dialog)
    assert dialog.workers.text() == "automatic (2)" and dialog.answer() == (1, 0)
    dialog.rings.setValue(2)
    dialog.workers.setValue(1)
    assert dialog.answer() == (2, 1)
    settings = QSettings("Unroll", "Unroll")
    try:
        window.dialogs_script.paths = [(1, 1)]
        window.spawner.grow_dialog("s1")
        assert settings.value(GROW_WORKERS, 0, int) == 1 and grow_workers("classical") == 1
        wait_jobs(qtbot, window, 60000)
        assert len(window.world.scenes) > 1
    finally:
        settings.remove(GROW_WORKERS)
