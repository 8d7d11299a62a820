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


def badge_pixels(node) -> int:
    """How many pixels of the card's painting have the depth badge's colour."""
    import numpy as np
    from PySide6.QtGui import QImage, QPainter
    rect = node.boundingRect()
    image = QImage(int(rect.width()), int(rect.height()), QImage.Format_RGB32)
    image.fill(0)
    painter = QPainter(image)
    painter.translate(-rect.left(), -rect.top())
    node.paint(painter, None)
    painter.end()
    bits = image.constBits()
    a = np.frombuffer(bits, np.uint8).reshape(image.height(), image.bytesPerLine())
    bgra = a[:, :image.width() * 4].reshape(image.height(), image.width(), 4)
    b, g, r = (bgra[..., k].astype(int) for k in range(3))
    return int(((r > 230) & (g > 160) & (g < 186) & (b > 45) & (b < 85)).sum())   # not the star


def test_a_spawn_checks_its_depth_and_a_disagreeing_scene_carries_a_badge(qtbot, demo_window):
    from dataclasses import replace
    from editor.qt.commands import UpdateSceneCommand
    from editor.qt.status import card_tooltip
    w = demo_window
    w.spawn_panel.backend.setCurrentText("none")
    w.spawner.spawn("s1", 0.0, 0.3)
    qtbot.waitUntil(lambda: "s2" in w.world.scenes, timeout=30000)
    check = w.world.scene("s2").lineage.depth_check
    assert check["references"] == ["s1"] and check["disagreement"] < 0.02  # in the worker
    node = w.grid.nodes["s2"]
    assert badge_pixels(node) == 0 and "disagrees" not in card_tooltip(w.world, "s2")
    lineage = w.world.scene("s2").lineage
    wrong = replace(lineage, depth_check={**check, "disagreement": 0.14})
    w.session.push(UpdateSceneCommand(w.world, "s2", "Check depth", lineage=wrong))
    from editor.qt.grid_detail import cache_as_thumbnail
    for zoomed_out in (True, False):          # a corner far out, a "⚠ depth" tag near
        cache_as_thumbnail(node, zoomed_out)
        assert badge_pixels(node) > 20
    assert ("Its depth disagrees with its neighbours' (“Plaza”) by 14 % (median)"
            in card_tooltip(w.world, "s2"))
    w.undo_stack.undo()
    assert badge_pixels(node) == 0


def test_the_surface_export_dialog_offers_the_proxies_in_a_check_box(qtbot):
    from editor.qt.export_dialog import PROXIES_LABEL, SurfaceExportDialog
    none = SurfaceExportDialog("glb", ["Plaza", "Plaza → N"], 2)
    qtbot.addWidget(none)
    assert none.proxies.text() == PROXIES_LABEL and none.proxies.isChecked()
    assert none.ok.isEnabled()
    none.proxies.setChecked(False)                # nothing would be left to export
    assert not none.ok.isEnabled() and not none.note.isHidden()
    some = SurfaceExportDialog("ply", ["Plaza → N"], 3)
    qtbot.addWidget(some)
    assert not some.proxies.isChecked() and some.ok.isEnabled()
    assert "1 of 3 scenes have no depth (“Plaza → N”)" in some.findChildren(
        type(some.note))[0].text()


@pytest.mark.parametrize("proxies", [True, False])
def test_a_glb_of_a_world_partly_without_depth_takes_the_check_boxs_answer(
        qtbot, demo_window, tmp_path, proxies):
    import trimesh
    from editor.qt.commands import AddSceneCommand
    from editor.ops import placing
    w = demo_window
    pano = w.world.scene("s1").panorama.get()
    scene, pairs = placing.place_known(w.world, pano, (0.35, 0.0), "No depth", "test", None)
    w.session.push(AddSceneCommand(w.world, scene, pairs))
    w.dialogs.proxies_answer = proxies
    w.session.export(tmp_path / "w.glb", "glb")
    qtbot.waitUntil(lambda: not w.jobs.active(), timeout=60000)
    assert w.dialogs.proxies_asked[-1] == ("glb", ["No depth"], 2)
    assert not w.dialogs.errors
    nodes = [n for n in trimesh.load(tmp_path / "w.glb").graph.nodes_geometry]
    assert len(nodes) == (2 if proxies else 1)


def test_check_depth_measures_every_scene_and_badges_the_wrong_one(qtbot, demo_window):
    import numpy as np
    from editor.qt.commands import AddSceneCommand
    from editor.ops import placing
    from editor.geometry import synth
    w = demo_window
    for at, title, scale in (((0.0, 0.35), "East", 1.0), ((0.35, 0.0), "Too far", 1.3)):
        render = synth.render_demo(*at, 256, supersample=1)
        scene, pairs = placing.place_known(w.world, render.image, at, title, "test",
                                           (render.depth * scale).astype(np.float32))
        w.session.push(AddSceneCommand(w.world, scene, pairs))
    w.actions["check_depth"].trigger()
    qtbot.waitUntil(lambda: not w.jobs.active(), timeout=60000)
    assert w.undo_stack.undoText() == "Check depth of 3 scene(s)"
    assert w.world.scene("s3").lineage.depth_check["references"] == ["s1", "s2"]
    badges = {sid: badge_pixels(node) for sid, node in w.grid.nodes.items()}
    assert badges["s3"] > 20 and badges["s1"] == badges["s2"] == 0, badges
    w.undo_stack.undo()
    assert not w.world.scene("s3").lineage.depth_check


def test_a_spawn_stands_when_its_depth_cannot_be_checked(qtbot, demo_window, monkeypatch):
    from editor.base.errors import WorldFileError
    from editor.ops import world_depth

    def unreadable(*args, **kwargs):
        raise WorldFileError("w.world", "the depth of s1 is damaged")

    monkeypatch.setattr(world_depth, "measure_new", unreadable)
    w = demo_window
    w.spawn_panel.backend.setCurrentText("none")
    w.spawner.spawn("s1", 0.0, 0.3)
    qtbot.waitUntil(lambda: "s2" in w.world.scenes, timeout=30000)
    assert not w.world.scene("s2").lineage.depth_check and not w.dialogs.errors


def test_a_grow_checks_the_depth_of_every_scene_it_makes(qtbot, demo_window):
    w = demo_window
    w.spawn_panel.backend.setCurrentText("none")
    job = w.spawner.grow("s1", 1)
    qtbot.waitUntil(lambda: not w.jobs.active(), timeout=120000)
    assert job.done == job.total > 0
    grown = [s for s in w.world.scenes.values() if s.id != "s1"]
    assert len(grown) == 4
    for scene in grown:
        check = scene.lineage.depth_check
        assert "s1" in check["references"] and check["disagreement"] < 0.02, scene.id
