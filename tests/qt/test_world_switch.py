"""Work started in one world never lands in the next one opened (a spawn, a grow)."""

import numpy as np
import pytest

pytest.importorskip("PySide6")

from editor.ops import worlds  # noqa: E402
from tests.qt.test_grow_parallel_gui import one_worker  # noqa: E402,F401 — a fixture
from tests.qt.test_gui import wait_jobs, window  # noqa: E402,F401 — the fixture


def test_a_spawn_that_ends_after_another_world_opened_stays_out_of_it(qtbot, window):  # noqa: F811
    job = window.spawner.spawn(window.world.start, 90.0, 0.35)
    assert job is not None
    other = worlds.world_from_panorama(np.full((128, 256, 3), 90, np.uint8), "Other", "", "")
    window.session.set_world(other)
    wait_jobs(qtbot, window, 60000)
    assert list(window.world.scenes) == [other.start]
    assert not window.session.undo_stack.count()


def test_opening_another_world_while_jobs_run_asks_first(qtbot, window):  # noqa: F811
    job = window.spawner.spawn(window.world.start, 90.0, 0.35)
    window.dialogs_script.confirm_answer = False
    assert not window.session.may_leave()
    assert "Jobs are running" in window.dialogs_script.confirms
    assert not job.state.ended and not job.cancel_event.is_set()
    wait_jobs(qtbot, window, 60000)
    assert len(window.world.scenes) == 2   # it ran to the end, in its own world


def test_a_cancelled_grow_keeps_the_scenes_it_finished(qtbot, window, one_worker):  # noqa: F811
    from editor.qt.jobs import JobState
    messages = []
    window.spawner.message.connect(messages.append)
    job = window.spawner.grow(window.world.start, 1)
    qtbot.waitUntil(lambda: job.done >= 1, timeout=60000)
    window.jobs.cancel(job.id)
    wait_jobs(qtbot, window, 60000)
    assert job.state == JobState.CANCELLED
    kept = len(window.world.scenes) - 1
    assert 1 <= kept < 4 and any("Grow cancelled" in m and f"{kept} scene" in m
                                 for m in messages)
    window.session.undo_stack.undo()      # one step takes them all back
    assert list(window.world.scenes) == [window.world.start]


def test_a_grow_abandoned_by_opening_another_world_lands_nowhere(
        qtbot, window, one_worker):  # noqa: F811
    job = window.spawner.grow(window.world.start, 1)
    qtbot.waitUntil(lambda: job.done >= 1, timeout=60000)
    other = worlds.world_from_panorama(np.full((128, 256, 3), 90, np.uint8), "Other", "", "")
    window.session.set_world(other)
    wait_jobs(qtbot, window, 60000)
    assert list(window.world.scenes) == [other.start] and job.meta.get("abandoned")
