"""Depth in the editor (issue 20): the dial's free distance, the disagreement badge, the
export of a world without depth."""

import pytest

pytest.importorskip("PySide6")

from editor.ops import worlds  # noqa: E402
from editor.qt.app import MainWindow  # noqa: E402
from editor.qt.controllers.clearance import MEASURING, NO_DEPTH  # noqa: E402
from tests.qt.test_gui import ScriptedDialogs  # noqa: E402


@pytest.fixture
def demo_window(qtbot, tmp_path):
    """The demo world (exact depth) in a window."""
    w = MainWindow(dialogs=ScriptedDialogs(), recovery_folder=tmp_path / "recovery")
    qtbot.addWidget(w)
    w.resize(1200, 800)
    w.show()
    w.session.set_world(worlds.demo_world(256, supersample=1), modified=False)
    yield w
    w.dialogs.save_answer = "discard"
    w.close()


def wait_views(qtbot, w):
    qtbot.waitUntil(lambda: not w.view_jobs.active(), timeout=20000)


def test_the_dial_says_how_far_is_free_and_warns_past_it(qtbot, demo_window):
    w, panel = demo_window, demo_window.spawn_panel
    from editor.geometry.clearance import obstacle_ahead
    rock = obstacle_ahead(w.world.scene("s1").depth.get(), 270.0, w.world.camera_height)
    assert rock is not None
    panel.follow.setChecked(False)
    w.grid.select("s1")
    wait_views(qtbot, w)
    assert panel.dial.clearance is not None and panel.free_note.text() != MEASURING
    panel.set_yaw(270.0)
    panel.step.setValue(round(rock.free, 2) - 0.05)
    assert panel.free_note.text() == (f"Free ahead: {rock.free:.2f} "
                                      f"(a surface at {rock.distance:.2f})")
    assert not panel.button.toolTip()
    panel.step.setValue(rock.distance + 0.1)        # past the rock: the spawn would fail
    assert panel.free_note.text().startswith("This step walks into a surface "
                                             f"{rock.distance:.2f} ahead")
    assert "refused" in panel.button.toolTip()
    # Turning away from it: nothing in the way.
    free_ways = [yaw for yaw in range(360) if panel.dial.clearance.distances[yaw] == float("inf")]
    panel.set_yaw(float(free_ways[0]))
    assert panel.free_note.text().startswith("Free ahead: nothing in the way")
    # Measured once per depth: showing the scene again asks no job.
    before = len(w.view_jobs.jobs)
    w.show_scene("s1")
    assert len(w.view_jobs.jobs) == before and panel.dial.clearance is not None


def test_a_scene_without_depth_says_the_free_distance_is_unknown(qtbot, demo_window):
    from editor.qt.commands import UpdateSceneCommand
    w = demo_window
    w.grid.select("s1")
    w.session.push(UpdateSceneCommand(w.world, "s1", "Drop depth", depth=None))
    assert w.spawn_panel.free_note.text() == NO_DEPTH
    assert w.spawn_panel.dial.clearance is None
    w.grid.select(None)                          # no scene: nothing said
    assert w.spawn_panel.free_note.isHidden()


def test_a_new_depth_is_measured_again_and_its_undo_shows_the_old(qtbot, demo_window):
    import numpy as np
    from editor.qt.commands import UpdateSceneCommand
    from editor.world.model import ImageRef
    w, panel = demo_window, demo_window.spawn_panel
    w.grid.select("s1")
    wait_views(qtbot, w)
    first = panel.dial.clearance
    flat = np.full(w.world.scene("s1").depth.shape, np.inf, np.float32)   # nothing near
    w.session.push(UpdateSceneCommand(w.world, "s1", "Import depth", depth=ImageRef(flat)))
    wait_views(qtbot, w)
    assert np.isinf(panel.dial.clearance.distances).all()
    w.undo_stack.undo()
    assert panel.dial.clearance is first     # kept per depth: no new measurement
