"""The editor window, its views, commands and jobs (pytest-qt, offscreen)."""

import os
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("PySide6")
from PySide6.QtCore import QPoint, QPointF, Qt  # noqa: E402

from editor.restoration import restore  # noqa: E402
from editor.ops import spawn, worlds  # noqa: E402
from editor.geometry import walk  # noqa: E402
from editor.qt.app import MainWindow  # noqa: E402
from editor.world.document import Document  # noqa: E402
from editor.qt.jobs import JobManager, JobState  # noqa: E402
from editor.pano_view import Hotspot, PanoView  # noqa: E402
from editor.geometry.perspective import perspective_view, view_directions  # noqa: E402


class ScriptedDialogs:
    """Answers the window's questions from a script and records its errors."""

    def __init__(self):
        self.errors, self.confirms, self.save_answer = [], [], "discard"
        self.infos: list = []
        self.paths: list = []
        self.confirm_answer = True
        self.proxies_asked: list = []
        self.proxies_answer: bool | None | str = "default"

    def error(self, title, text):
        self.errors.append((title, text))

    def confirm(self, title, text):
        self.confirms.append(title)
        return self.confirm_answer

    def save_discard_cancel(self, text):
        return self.save_answer

    def open_path(self, *a):
        return self.paths.pop(0) if self.paths else None

    def open_paths(self, *a):
        return [self.paths.pop(0)] if self.paths else []

    def save_path(self, *a):
        return self.paths.pop(0) if self.paths else None

    def text(self, title, label, value):
        return self.paths.pop(0) if self.paths else None

    def integer(self, title, label, value, lo, hi):
        return self.paths.pop(0) if self.paths else value

    def grow(self, rings, workers, automatic):
        """(rings, workers) from `paths` when a test puts them there, else as offered."""
        return self.paths.pop(0) if self.paths else (rings, workers)

    def information(self, title, text):
        self.infos.append((title, text))

    def surface_proxies(self, fmt, missing, total):
        """The 3-D export's check box as its dialog starts (checked: no scene has depth),
        or `proxies_answer` when a test sets one (None: cancel)."""
        self.proxies_asked.append((fmt, list(missing), total))
        return self.proxies_answer if self.proxies_answer != "default" else \
            len(missing) == total


class SlowRestorer:
    """Ten steps of 0.2 s, cancellable between steps; can be told to fail."""

    name = "slow"
    fail = False

    def restore(self, image, stretch, settings, progress=None, cancel=None, holes=None):
        for i in range(10):
            restore.check_cancel(cancel)
            time.sleep(0.2)
            if progress:
                progress(i + 1, 10)
            if self.fail and i == 2:
                raise RuntimeError("model exploded")
        return image


@pytest.fixture
def window(qtbot, tmp_path, small_demo_pano):
    dialogs = ScriptedDialogs()
    w = MainWindow(dialogs=dialogs, recovery_folder=tmp_path / "recovery")
    qtbot.addWidget(w)
    w.resize(1200, 800)
    w.show()
    w.session.set_world(worlds.world_from_panorama(small_demo_pano, "GUI world", "a plaza", "test"),
                modified=True)
    w.dialogs_script = dialogs
    w.session.tours.open_url = lambda url: None  # "Open in browser" opens nothing here
    yield w
    dialogs.save_answer = "discard"
    w.close()


def wait_jobs(qtbot, w, timeout=20000):
    qtbot.waitUntil(lambda: not w.jobs.active(), timeout=timeout)
    qtbot.wait(20)


QT_LAYER = {"qt", "grid_view", "pano_view"}  # editor.qt and the two views beside it


def test_core_imports_without_qt():
    """Every module but the Qt layer imports with PySide6 blocked (found, not listed)."""
    import pkgutil
    import editor
    core = [m.name for m in pkgutil.walk_packages(editor.__path__, "editor.")
            if m.name.split(".")[1] not in QT_LAYER and m.name != "editor.__main__"]
    assert "editor.tours.pannellum" in core and "editor.world.world_lock" in core
    code = ("import importlib, sys; sys.modules['PySide6'] = None; "
            f"[importlib.import_module(m) for m in {core!r}]; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=os.getcwd()))
    assert r.stdout.strip() == "ok", r.stderr


def test_spawn_runs_in_a_worker_and_undo_removes_it(qtbot, window):
    main_thread_before = window.grid.nodes.keys() == {"s1"}
    assert main_thread_before
    window.grid.select("s1")
    window.spawn_panel.set_yaw(90.0)
    window.spawn_panel.follow.setChecked(False)
    job = window.spawner.spawn("s1", 90.0, 0.3)
    assert job.id in window.grid.placeholders  # a placeholder shows while it runs
    wait_jobs(qtbot, window)
    assert job.state == JobState.FINISHED
    assert set(window.world.scenes) == {"s1", "s2"}
    assert window.world.scenes["s2"].cell == (1, 0)
    assert ("s1", "s2") in window.world.links and ("s2", "s1") in window.world.links
    assert "s2" in window.grid.nodes and not window.grid.placeholders
    assert window.isWindowModified()
    window.undo_stack.undo()
    assert set(window.world.scenes) == {"s1"} and not window.world.links
    assert "s2" not in window.grid.nodes and not window.grid.links
    window.undo_stack.redo()
    assert "s2" in window.world.scenes and ("s2", "s1") in window.world.links


def test_grid_click_on_plus_cell_spawns_there(qtbot, window):
    window.grid.select("s1")
    ghosts = {g.cell: g for g in window.grid.ghosts}
    assert set(ghosts) == {(0, -1), (1, 0), (0, 1), (-1, 0)}
    with qtbot.waitSignal(window.grid.spawnRequested) as sig:
        window.grid.request_spawn_at("s1", (0, 1))
    assert sig.args[1] == pytest.approx(180.0)
    wait_jobs(qtbot, window)
    scene = window.world.scenes["s2"]
    assert scene.cell == (0, 1) and scene.position[0] == pytest.approx(-0.35)


def test_cancel_stops_promptly_and_leaves_world_unchanged(qtbot, window):
    restore.register_backend("slow", SlowRestorer)
    window.spawn_panel.backend.addItem("slow")
    window.spawn_panel.backend.setCurrentText("slow")
    job = window.spawner.spawn("s1", 0.0, 0.3)
    qtbot.waitUntil(lambda: job.done >= 2, timeout=10000)
    t = time.perf_counter()
    window.jobs.cancel(job.id)
    qtbot.waitUntil(lambda: job.state.ended, timeout=3000)
    assert time.perf_counter() - t < 1.0
    assert job.state == JobState.CANCELLED
    assert set(window.world.scenes) == {"s1"} and window.undo_stack.count() == 0
    assert not window.grid.placeholders


def test_failed_job_reports_and_leaves_world_unchanged(qtbot, window):
    class Failing(SlowRestorer):
        fail = True
    restore.register_backend("failing", Failing)
    window.spawn_panel.backend.addItem("failing")
    window.spawn_panel.backend.setCurrentText("failing")
    job = window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    assert job.state == JobState.FAILED and "model exploded" in job.error
    assert window.dialogs_script.errors and "model exploded" in window.dialogs_script.errors[-1][1]
    assert set(window.world.scenes) == {"s1"}


def test_queued_spawns_run_one_after_another(qtbot, window):
    jobs = [window.spawner.spawn("s1", yaw, 0.3) for yaw in (0.0, 90.0, 180.0)]
    assert len(window.grid.placeholders) == 3
    wait_jobs(qtbot, window)
    assert all(j.state == JobState.FINISHED for j in jobs)
    assert len(window.world.scenes) == 4 and window.undo_stack.count() == 3


def test_edits_are_undoable(qtbot, window):
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    window.rename("s2", "North hall")
    window.move_scene("s2", (3, 3))
    window.set_start("s2")
    window.delete_scene("s1")
    assert set(window.world.scenes) == {"s2"}
    for _ in range(4):
        window.undo_stack.undo()
    s2 = window.world.scenes["s2"]
    assert s2.title != "North hall" and s2.cell == (0, -1) and window.world.start == "s1"
    assert ("s1", "s2") in window.world.links


def test_drag_is_one_move_request(qtbot, window):
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    node = window.grid.nodes["s2"]
    node.setPos(QPointF(2 * 160.0, 2 * 160.0))
    with qtbot.waitSignal(window.grid.moveRequested) as sig:
        window.grid.node_dropped(node)
    assert sig.args == ["s2", (2, 2)]
    assert window.world.scenes["s2"].cell == (2, 2) and window.undo_stack.count() == 2
    assert window.grid.nodes["s2"].pos() == QPointF(320.0, 320.0)


def grid_cards(grid):
    return list(grid.nodes.values()) + list(grid.placeholders.values())


def assert_cards_apart(grid):
    rects = [(c.scene_id, c.sceneBoundingRect()) for c in grid_cards(grid)]
    for i, (a, ra) in enumerate(rects):
        for b, rb in rects[i + 1:]:
            assert not ra.intersects(rb), f"{a} overlaps {b}"


@pytest.fixture(scope="module")
def one_spawn(small_demo_pano):
    """One real spawn's pixels, reused for every spawn of the layout worlds (no new warps)."""
    return spawn.spawn_scene(small_demo_pano, spawn.SpawnRequest("s1", 90.0, 0.35))


def world_of_spawns(pano, result, spawns):
    """s1 at (0, 0), then (parent, yaw, step) spawns: in the cardinal cell if free, else
    off-grid (make_spawned_scene's rule, as in the editor and the CLI)."""
    from dataclasses import replace
    world = worlds.world_from_panorama(pano, "Layout", "", "test")
    for parent, yaw, step in spawns:
        spawn.apply_spawn(world, replace(result, request=spawn.SpawnRequest(parent, yaw, step)))
    return world


LAYOUT_WORLDS = {
    "the issue": [("s1", 90.0, 0.35), ("s1", 80.0, 0.35)],
    # Next to taken cells (a spawn into one is refused now: PlaceTaken).
    "stacked on cells": [("s1", 90.0, 0.35), ("s1", 88.0, 0.35), ("s1", 92.0, 0.35),
                         ("s2", 268.0, 0.35), ("s1", 0.0, 0.35), ("s1", 2.0, 0.35)],
    "a fan": [("s1", 90.0, 0.35)] + [("s1", y, 0.35) for y in (60, 70, 80, 100, 110, 120)],
    "random": [(f"s{k}", float(y), float(st)) for k, (y, st) in enumerate(zip(
        np.random.default_rng(3).uniform(0, 360, 14),
        np.random.default_rng(4).uniform(0.15, 0.6, 14)), start=1)],
}


@pytest.mark.parametrize("name", LAYOUT_WORLDS)
def test_off_grid_cards_never_cover_other_cards(qtbot, small_demo_pano, one_spawn, name):
    from editor.qt.bridge import WorldBridge
    from editor.grid_view import GridView
    world = world_of_spawns(small_demo_pano, one_spawn, LAYOUT_WORLDS[name])
    assert any(s.cell is None for s in world.scenes.values())
    grid = GridView(WorldBridge(world))
    qtbot.addWidget(grid)
    assert_cards_apart(grid)
    for sid, node in grid.nodes.items():  # on-grid cards stay in their cells
        if world.scenes[sid].cell is not None:
            assert node.pos() == grid.scene_pos(world.scenes[sid])
    again = GridView(WorldBridge(world))  # deterministic: the same world, the same picture
    qtbot.addWidget(again)
    assert {k: n.pos() for k, n in again.nodes.items()} == \
           {k: n.pos() for k, n in grid.nodes.items()}


def test_cards_stay_apart_while_spawning_and_after_undo(qtbot, window):
    window.spawner.spawn("s1", 90.0, 0.3)
    wait_jobs(qtbot, window)
    for yaw in (80.0, 100.0, 110.0):  # off-grid, beside the scene east
        window.spawner.spawn("s1", yaw, 0.3)
    assert len(window.grid.placeholders) == 3
    assert_cards_apart(window.grid)  # the placeholders too
    wait_jobs(qtbot, window)
    assert len(window.grid.nodes) == 5
    assert_cards_apart(window.grid)
    s2 = window.grid.nodes["s2"]
    s2.setPos(QPointF(0, 160.0))  # drag s2 to (0, 1): the off-grid cards get its old place
    window.grid.node_dropped(s2)
    assert window.world.scenes["s2"].cell == (0, 1)
    assert_cards_apart(window.grid)
    window.undo_stack.undo()
    window.undo_stack.undo()
    assert_cards_apart(window.grid)
    window.grid.select("s3")
    assert window.grid.current() == "s3"


def test_off_grid_tag_is_readable_on_a_white_sky(qtbot, small_demo_pano, one_spawn):
    from PySide6.QtGui import QImage, QPainter
    from editor.qt.bridge import WorldBridge
    from editor.grid_view import GridView
    from editor.world.model import ImageRef
    world = world_of_spawns(small_demo_pano, one_spawn, LAYOUT_WORLDS["the issue"])
    for scene in world.scenes.values():
        scene.thumbnail = ImageRef(np.full((64, 128, 3), 255, np.uint8))
    grid = GridView(WorldBridge(world))
    qtbot.addWidget(grid)

    def tag_corner(sid):
        """The thumbnail's top-left corner, where the tag goes, as gray levels."""
        node = grid.nodes[sid]
        box = node.boundingRect()
        image = QImage(int(box.width()), int(box.height()), QImage.Format_Grayscale8)
        image.fill(0)
        painter = QPainter(image)
        painter.translate(-box.topLeft())
        node.paint(painter, None)
        painter.end()
        gray = np.frombuffer(image.constBits(), np.uint8).reshape(
            image.height(), image.bytesPerLine())
        return gray[14:26, 14:44].copy()  # (the image frees its memory) a few px inside the thumbnail's corner (at 8, 8)

    assert tag_corner("s2").min() > 200  # on the grid: no tag, the white sky
    corner = tag_corner("s3")
    assert np.median(corner) < 80 and corner.max() > 200  # light text on a dark pill


def test_save_open_and_title(qtbot, window, tmp_path):
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    path = tmp_path / "gui.world"
    window.dialogs_script.paths = [str(path)]
    assert window.session.save()
    assert not window.isWindowModified() and "gui.world" in window.windowTitle()
    window.rename("s2", "Renamed")
    assert window.isWindowModified()
    assert window.session.save() and not window.isWindowModified()
    world, doc = Document.open(path)
    assert world.scenes["s2"].title == "Renamed" and world.scenes["s2"].distorted is not None
    doc.close()
    assert window.session.open(path)
    assert window.world.scenes["s2"].title == "Renamed"


def test_autosave_and_recovery_after_a_crash(qtbot, tmp_path, small_demo_pano):
    folder = tmp_path / "recovery"
    crashed = MainWindow(dialogs=ScriptedDialogs(), recovery_folder=folder)
    qtbot.addWidget(crashed)
    crashed.session.set_world(worlds.world_from_panorama(small_demo_pano, "Lost?", "", "test"),
                      modified=True)
    crashed.spawner.spawn("s1", 90.0, 0.3)
    wait_jobs(qtbot, crashed)  # a finished job triggers an autosave
    crashed.rename("s2", "Precious")
    crashed.session.wait_for_autosave()
    crashed.session.autosave()  # (the timer's job)
    crashed.session.wait_for_autosave()
    qtbot.waitUntil(lambda: not crashed.session.autosaver.busy, timeout=5000)
    assert crashed.session.autosaver.slot.world_path.exists()
    # The "crash": the window is never closed cleanly. A new session starts.
    dialogs = ScriptedDialogs()
    fresh = MainWindow(dialogs=dialogs, recovery_folder=folder)
    qtbot.addWidget(fresh)
    assert fresh.session.offer_recovery()
    assert dialogs.confirms == ["Recover unsaved work?"]
    assert fresh.world.scenes["s2"].title == "Precious" and fresh.isWindowModified()
    assert fresh.world.scenes["s2"].panorama.get().shape == small_demo_pano.shape
    out = tmp_path / "saved.world"
    dialogs.paths = [str(out)]
    assert fresh.session.save()
    fresh.close()
    crashed.jobs.shutdown(), crashed.previews.shutdown(), crashed.session.autosaver.jobs.shutdown()
    world, doc = Document.open(out)
    assert world.scenes["s2"].title == "Precious"
    doc.close()


def test_close_with_running_job_asks_and_cancels(qtbot, window):
    restore.register_backend("slow", SlowRestorer)
    window.spawn_panel.backend.addItem("slow")
    window.spawn_panel.backend.setCurrentText("slow")
    job = window.spawner.spawn("s1", 0.0, 0.3)
    qtbot.waitUntil(lambda: job.state == JobState.RUNNING, timeout=5000)
    window.dialogs_script.confirm_answer = False
    assert not window.close()
    assert window.dialogs_script.confirms[-1] == "Jobs are running"
    window.dialogs_script.confirm_answer = True
    assert window.close()
    assert job.state in (JobState.CANCELLED, JobState.RUNNING)
    assert job.future.done()


def test_import_panorama_adds_an_unlinked_scene(qtbot, window, tmp_path):
    from PIL import Image
    good, bad = tmp_path / "hall.png", tmp_path / "square.png"
    Image.fromarray(np.zeros((64, 128, 3), np.uint8)).save(good)
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(bad)
    window._import_files([str(good), str(bad)], (4, 4))
    assert window.world.scenes["s2"].title == "hall" and window.world.scenes["s2"].cell == (4, 4)
    assert "twice as wide" in window.dialogs_script.errors[-1][1]
    assert len(window.world.scenes) == 2


def test_pano_view_renders_the_perspective_view(qtbot, small_demo_pano):
    view = PanoView()
    qtbot.addWidget(view)
    view.resize(320, 200)
    view.set_panorama(small_demo_pano)
    view.set_view(30.0, 10.0, 80.0)
    frame = view.render_frame()
    w, h = view.render_size()
    assert np.array_equal(frame, perspective_view(small_demo_pano, 30.0, 10.0, 80.0, w, h,
                                                  interpolated=True))


def test_a_dragged_view_draws_smaller_frames_and_the_full_one_when_it_stops(qtbot,
                                                                           small_demo_pano):
    from PySide6.QtCore import QPoint
    from editor.pano_view import DRAG_SCALE
    view = PanoView()
    qtbot.addWidget(view)
    view.resize(400, 240)
    view.set_panorama(small_demo_pano)
    view.show()
    qtbot.waitExposed(view)
    full = view.render_size()
    small = (int(full[0] * DRAG_SCALE), int(full[1] * DRAG_SCALE))
    qtbot.mousePress(view, Qt.LeftButton, pos=QPoint(200, 120))
    qtbot.mouseMove(view, QPoint(230, 140))
    view.grab()
    assert view._frame_key[-1] == small and view._frame.width() == full[0]  # enlarged
    assert view.yaw != 0.0 and view.pitch != 0.0
    qtbot.waitUntil(lambda: view.grab() is not None and view._frame_key[-1] == full,
                    timeout=3000)  # held still: the full frame
    qtbot.mouseMove(view, QPoint(260, 150))
    view.grab()
    assert view._frame_key[-1] == small
    qtbot.mouseRelease(view, Qt.LeftButton, pos=QPoint(260, 150))
    view.grab()
    assert view._frame_key[-1] == full


def test_projection_agrees_with_the_rendered_rays(qtbot):
    from editor.geometry.equirect import directions
    view = PanoView()
    qtbot.addWidget(view)
    view.resize(400, 300)
    view.set_view(25.0, -15.0, 90.0)
    rays = view_directions(25.0, -15.0, 90.0, 400, 300)
    for yaw, pitch in [(25.0, -15.0), (10.0, -40.0), (60.0, 5.0)]:
        pt = view.project(yaw, pitch)
        ray = rays[int(pt.y()), int(pt.x())]
        assert np.dot(ray, directions(yaw, pitch)) > 0.9999, (yaw, pitch)


def test_hotspot_click_and_drag_to_look(qtbot, small_demo_pano):
    view = PanoView()
    qtbot.addWidget(view)
    view.resize(400, 300)
    view.show()
    view.set_panorama(small_demo_pano, [Hotspot("s9", 10.0, -20.0, "Nine")])
    view.set_view(0.0, -10.0, 90.0)
    pt = view.project(10.0, -20.0).toPoint()
    with qtbot.waitSignal(view.hotspotActivated) as sig:
        qtbot.mouseClick(view, Qt.LeftButton, pos=pt)
    assert sig.args == ["s9"]
    with qtbot.waitSignal(view.viewChanged):
        qtbot.mousePress(view, Qt.LeftButton, pos=QPoint(200, 150))
        qtbot.mouseMove(view, QPoint(100, 150))
        qtbot.mouseRelease(view, Qt.LeftButton, pos=QPoint(100, 150))
    assert view.yaw > 10.0  # dragging left turns right
    qtbot.keyClick(view, Qt.Key_Left)
    view.set_flat(True)
    assert view.render_frame().shape[1] == 2 * view.render_frame().shape[0]


def test_walking_between_linked_scenes(qtbot, window):
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    window.grid.select("s1")
    assert [h.target for h in window.pano.hotspots] == ["s2"]
    window.pano.set_view(0.0, -10.0, 90.0)
    with qtbot.waitSignal(window.pano.walkFinished, timeout=5000):
        window.walk_to("s2")
    assert window.grid.current() == "s2"
    assert window.pano.last_walk_frames >= 5


def test_walking_between_scenes_with_depth_goes_through_their_depth(qtbot, window,
                                                                   monkeypatch):
    window.session.set_world(worlds.demo_world(256, supersample=1), modified=True)
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    assert window.world.scene("s2").depth_origin == "carried"
    window.grid.select("s1")
    planned = []
    real_plan = walk.plan_walk
    monkeypatch.setattr(walk, "plan_walk", lambda *a: planned.append(a) or real_plan(*a))
    with qtbot.waitSignal(window.pano.walkFinished, timeout=5000):
        window.walk_to("s2")
    assert window.grid.current() == "s2"
    assert all(isinstance(s, walk.DepthSurface) for s in planned[0][-2:])


def test_compare_dialog_synchronizes_and_wipes(qtbot, window):
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    window.grid.select("s2")
    dlg = window.compare("s2")
    qtbot.addWidget(dlg)
    dlg.left.set_view(45.0, 5.0, 70.0)
    assert (dlg.right.yaw, dlg.right.pitch, dlg.right.hfov) == (45.0, 5.0, 70.0)
    assert dlg.wipe.yaw == 45.0
    dlg.modes.button(1).setChecked(True)
    dlg.wipe.resize(200, 100)
    dlg.wipe.set_split(0.5)
    frame = dlg.wipe.render_frame()
    scene = window.world.scenes["s2"]
    w, h = dlg.wipe.render_size()
    left = perspective_view(scene.distorted.get(), 45.0, 5.0, 70.0, w, h, interpolated=True)
    right = perspective_view(scene.panorama.get(), 45.0, 5.0, 70.0, w, h, interpolated=True)
    cut = int(round(0.5 * w))
    assert np.array_equal(frame[:, :cut], left[:, :cut])
    assert np.array_equal(frame[:, cut:], right[:, cut:])
    dlg.close()


@pytest.fixture
def refined_compare(qtbot, window, monkeypatch):
    """A spawned 256 px scene, and compare mode previewing anything wider than 128 px."""
    from editor.qt import compare
    monkeypatch.setattr(compare, "PREVIEW_WIDTH", 128)
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    return compare


def test_compare_shows_a_small_level_first_and_refines_it(qtbot, window, refined_compare):
    dlg = window.compare("s2")
    qtbot.addWidget(dlg)
    assert dlg.isVisible() and dlg.refining is not None
    assert {v.panorama.shape[1] for v in (dlg.left, dlg.right, dlg.wipe)} == {128}
    assert dlg.wipe._second[0].shape[1] == 128 and dlg.left.has_stretch
    assert "refining" in dlg.note.text() and dlg.note.isVisible()
    dlg.left.set_view(30.0, 0.0, 80.0)  # looking around meanwhile
    qtbot.waitUntil(lambda: dlg.left.panorama.shape[1] == 256, timeout=10000)
    scene = window.world.scenes["s2"]
    assert np.array_equal(dlg.left.panorama, scene.distorted.get())
    assert np.array_equal(dlg.right.panorama, scene.panorama.get())
    assert dlg.wipe._second[0].shape[1] == 256 and dlg.left.has_stretch
    assert dlg.note.text() == "" and dlg.refining is None and not window.view_jobs.jobs
    assert dlg.right.yaw == 30.0  # the view stayed where it was
    dlg.close()


@pytest.mark.parametrize("when", ["while the job runs", "with its result on the way"])
def test_closing_compare_while_it_refines(qtbot, window, refined_compare, monkeypatch, when):
    import concurrent.futures
    import threading
    release = threading.Event()
    real = refined_compare.compare_levels

    def held_at_full(*images, max_width=None, cancel=None):
        if max_width is None:  # the job's call
            release.wait(10)
        return real(*images, max_width=max_width, cancel=cancel)

    monkeypatch.setattr(refined_compare, "compare_levels", held_at_full)
    dlg = window.compare("s2")
    qtbot.addWidget(dlg)
    job = dlg.refining
    if when == "while the job runs":
        qtbot.waitUntil(lambda: job.state == JobState.RUNNING, timeout=5000)
    else:  # the worker has reported "finished"; the GUI thread has not seen it yet
        release.set()
        concurrent.futures.wait([job.future], timeout=10)
    dlg.close()
    release.set()
    qtbot.waitUntil(lambda: job.state.ended, timeout=10000)
    qtbot.wait(20)
    assert job.state == (JobState.CANCELLED if when == "while the job runs"
                         else JobState.FINISHED)  # too late to cancel: dropped
    assert dlg.refining is None and dlg.left.panorama is None and dlg.wipe.panorama is None
    assert not window.view_jobs.jobs and not window.dialogs_script.errors


def test_compare_says_when_refining_fails(qtbot, window, refined_compare, monkeypatch):
    real = refined_compare.compare_levels

    def fails_at_full(*images, max_width=None, cancel=None):
        if max_width is None:
            raise MemoryError("6144×3072 is too much")
        return real(*images, max_width=max_width, cancel=cancel)

    monkeypatch.setattr(refined_compare, "compare_levels", fails_at_full)
    dlg = window.compare("s2")
    qtbot.addWidget(dlg)
    qtbot.waitUntil(lambda: dlg.refining is None, timeout=10000)
    assert "too much" in dlg.note.text() and dlg.left.panorama.shape[1] == 128
    dlg.close()


def test_rerun_restoration_keeps_old_until_chosen(qtbot, window):
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    old = window.world.scenes["s2"].panorama
    window.spawn_panel.backend.setCurrentText("none")
    window.spawner.rerun_restoration("s2")
    wait_jobs(qtbot, window)
    assert "s2" in window.spawner.candidates and window.world.scenes["s2"].panorama is old
    window.spawner.keep_version("s2", True)
    new = window.world.scenes["s2"]
    assert new.panorama is not old and new.lineage.backend == "none"
    assert np.array_equal(new.panorama.get(), new.distorted.get())
    window.undo_stack.undo()
    assert window.world.scenes["s2"].panorama is old


def test_live_preview_shows_the_warp(qtbot, window):
    window.grid.select("s1")
    window.spawn_panel.follow.setChecked(False)
    window.spawn_panel.set_yaw(90.0)
    window.spawn_panel.preview.setChecked(True)
    qtbot.waitUntil(lambda: window.spawner._preview_job is not None
                    and window.previews.jobs.get(window.spawner._preview_job) is None, timeout=5000)
    from editor.warp import warp_panorama
    # The default proxy is auto: this scene has no depth, so the floor at the panel's height.
    expected = warp_panorama(window.world.scenes["s1"].panorama.get(), 90.0, 0.35, "floor",
                             window.spawn_panel.height.value())
    assert np.array_equal(window.pano.panorama, expected)
    window.spawn_panel.preview.setChecked(False)
    assert np.array_equal(window.pano.panorama, window.world.scenes["s1"].panorama.get())


def test_job_manager_ends_every_job_exactly_once(qtbot):
    jm = JobManager()
    ended = []
    jm.jobEnded.connect(ended.append)

    def ok(p, c):
        return 1

    def bad(p, c):
        raise ValueError("x")

    jobs = [jm.submit("ok", ok), jm.submit("bad", bad), jm.submit("ok", ok)]
    jm.cancel(jobs[2].id)
    qtbot.waitUntil(lambda: len(ended) == 3, timeout=5000)
    qtbot.wait(50)
    assert sorted(ended) == sorted(j.id for j in jobs)
    assert jobs[0].state == JobState.FINISHED and jobs[1].state == JobState.FAILED
    assert jobs[2].state in (JobState.CANCELLED, JobState.FINISHED)
    jm.shutdown()


def test_jobs_panel_fits_the_state_and_shows_the_newest_job(qtbot):
    import threading
    from editor.qt.jobs_panel import MIN_VISIBLE_ROWS, JobsPanel
    jm = JobManager()
    panel = JobsPanel(jm)
    qtbot.addWidget(panel)
    panel.resize(900, panel.minimumSizeHint().height())  # the dock made as small as it goes
    panel.show()
    tree, header = panel.tree, panel.tree.header()
    release = threading.Event()
    jobs = [jm.submit(f"Spawn from Plaza → yaw {10 * k}°, step 0.35", lambda p, c: 1)
            for k in range(5)]
    qtbot.waitUntil(lambda: all(j.state.ended for j in jobs), timeout=5000)
    jobs[0].started -= 754.3  # a long one: "finished (754.3 s)"
    jm.jobChanged.emit(jobs[0].id)
    blocker = jm.submit("Grow 3 ring(s) around Plaza", lambda p, c: release.wait(5))
    jobs += [blocker] + [jm.submit(f"Queued {k}", lambda p, c: 1) for k in range(3)]
    try:
        qtbot.waitUntil(lambda: tree.topLevelItem(5).text(1) == "running", timeout=5000)
        assert tree.topLevelItem(0).text(1) == "finished (754.3 s)"
        assert header.sectionSize(1) >= max(tree.sizeHintForColumn(1),
                                             header.sectionSizeHint(1))
        assert header.sectionSize(0) > 300  # the title takes the width that is left
        assert sum(header.sectionSize(i) for i in range(4)) == tree.viewport().width()
        viewport = tree.viewport().rect()
        assert viewport.height() >= MIN_VISIBLE_ROWS * tree.visualItemRect(
            tree.topLevelItem(0)).height()
        assert viewport.contains(tree.visualItemRect(tree.topLevelItem(8)))
    finally:
        release.set()
        jm.shutdown()


def test_the_real_app_starts_offscreen_on_the_demo_world(tmp_path):
    """End to end: run_editor as `unroll` does, render the demo world, quit."""
    script = (
        "import sys\n"
        "from PySide6.QtCore import QTimer\n"
        "from PySide6.QtWidgets import QApplication\n"
        "app = QApplication([])\n"
        "from editor.qt.app import MainWindow, run_editor\n"
        "def check():\n"
        "    w = [x for x in app.topLevelWidgets() if isinstance(x, MainWindow)][0]\n"
        "    if w.jobs.active():\n"
        "        QTimer.singleShot(100, check); return\n"
        "    print('scenes', len(w.world.scenes), w.pano.panorama.shape, flush=True)\n"
        "    w._closed = True; w.jobs.shutdown(); w.session.autosaver.shutdown(); app.quit()\n"
        "QTimer.singleShot(200, check)\n"
        "sys.exit(run_editor(None))\n")
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PYTHONPATH=os.getcwd(),
               UNROLL_RECOVERY_DIR=str(tmp_path), HOME=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "scenes 1 (1024, 2048, 3)" in r.stdout
    assert "Traceback" not in r.stderr


def test_new_world_from_a_prompt_with_a_diffusion_model(qtbot, window, tmp_path):
    pytest.importorskip("onnx")
    import tiny_sd
    folder = tiny_sd.build(tmp_path / "sd", "optimum")
    window.spawn_panel.backend.setCurrentText("diffusion")
    window.spawn_panel.model.setText(str(folder))
    window.spawn_panel.steps.setValue(3)
    assert window.generator_model() == folder
    job = window.new_from_prompt("a glowing cave", folder, width=256)
    wait_jobs(qtbot, window)
    assert job.state == JobState.FINISHED, job.error
    assert window.world.prompt == "a glowing cave"
    assert window.world.scenes["s1"].panorama.shape == (128, 256, 3)
    # Spawning heals with img2img from the same model.
    job = window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    assert job.state == JobState.FINISHED, job.error
    assert window.world.scenes["s2"].lineage.backend == "diffusion"


def test_export_in_a_job_and_import_tour(qtbot, window, tmp_path):
    window.spawner.spawn("s1", 0.0, 0.3)
    wait_jobs(qtbot, window)
    job = window.session.export(tmp_path / "tour", "web")
    wait_jobs(qtbot, window)
    assert job.state == JobState.FINISHED and (tmp_path / "tour" / "index.html").is_file()
    window.dialogs_script.save_answer = "discard"
    assert window.session.import_tour(tmp_path / "tour")
    assert set(window.world.scenes) == {"s1", "s2"} and ("s1", "s2") in window.world.links
    (tmp_path / "bad.json").write_text("{nope")
    assert not window.session.import_tour(tmp_path / "bad.json")
    assert "bad.json" in window.dialogs_script.errors[-1][1]


def test_file_export_offers_meshes_and_says_when_a_tour_needs_a_server(qtbot, window,
                                                                        tmp_path):
    window.session.set_world(worlds.demo_world(256, supersample=1), modified=True)
    messages = []
    window.session.message.connect(messages.append)
    window.dialogs_script.paths = [str(tmp_path / "world.glb")]
    window.actions["export_glb"].trigger()
    wait_jobs(qtbot, window)
    assert (tmp_path / "world.glb").read_bytes()[:4] == b"glTF"
    window.dialogs_script.paths = [str(tmp_path / "pan")]
    window.actions["export_pannellum"].trigger()
    wait_jobs(qtbot, window)
    # Offered to open, through the local server (tests/qt/test_newcomer.py opens one).
    assert messages[-1] == f"Exported {tmp_path / 'pan'}"
    assert window.dialogs_script.confirms[-1] == "Export finished"


def test_world_settings_are_undoable(qtbot, window):
    panel = window.world_panel
    panel.title.setText("Crystal caves")
    panel.title.setModified(True)
    panel.title.editingFinished.emit()
    panel.height.setValue(0.45)
    panel.height.editingFinished.emit()
    assert window.world.title == "Crystal caves" and window.world.camera_height == 0.45
    assert window.spawn_panel.height.value() == pytest.approx(0.45)
    window.undo_stack.undo()
    window.undo_stack.undo()
    assert window.world.title == "GUI world" and window.world.camera_height == 0.3
    assert panel.title.text() == "GUI world"


def test_arrow_keys_walk_the_grid_selection(qtbot, window):
    for yaw in (0.0, 90.0):
        window.spawner.spawn("s1", yaw, 0.3)
    wait_jobs(qtbot, window)
    window.grid.select("s1")
    window.grid.setFocus()
    qtbot.keyClick(window.grid, Qt.Key_Up)
    assert window.grid.current() == "s2"  # north is up
    qtbot.keyClick(window.grid, Qt.Key_Down)
    qtbot.keyClick(window.grid, Qt.Key_Right)
    assert window.grid.current() == "s3"


def test_links_are_drawn_as_one_path_that_follows_the_world(qtbot, window, small_demo_pano):
    """All links in one path item (and one-way arrowheads in another), redrawn as links
    come and go; a click on a link finds it, as one on a line item did."""
    from editor.world.model import ImageRef, Lineage, Scene
    world = window.world
    for i, cell in ((2, (1, 0)), (3, (2, 0))):
        world.add_scene(Scene(f"s{i}", f"scene {i}", (0.35 * (i - 1), 0.0), cell, "",
                              Lineage(), ImageRef(small_demo_pano)))
    world.connect("s1", "s2")
    world.add_link("s2", "s3")
    grid = window.grid
    layer = grid.link_layer
    assert layer.lines.path().elementCount() == 4  # two lines: a move and a line each
    assert layer.arrows.path().elementCount() > 0 and grid.links[frozenset(("s2", "s3"))].one_way
    middle = (grid.nodes["s1"].pos() + grid.nodes["s2"].pos()) / 2
    grid.centerOn(middle)
    assert grid.itemAt(grid.mapFromScene(middle)) is layer.lines
    world.remove_link("s2", "s3")
    assert layer.lines.path().elementCount() == 2 and layer.arrows.path().isEmpty()


def test_minimap_moves_the_view(qtbot, window):
    for yaw in (0.0, 90.0, 180.0):
        window.spawner.spawn("s1", yaw, 0.3)
    wait_jobs(qtbot, window)
    grid = window.grid
    grid.zoom(3.0)
    grid.centerOn(grid.nodes["s1"])
    before = grid.mapToScene(grid.viewport().rect().center())
    target = grid.nodes["s3"].pos()
    scale, ox, oy = grid.minimap._frame()
    qtbot.mouseClick(grid.minimap, Qt.LeftButton,
                     pos=QPoint(int(target.x() * scale + ox), int(target.y() * scale + oy)))
    after = grid.mapToScene(grid.viewport().rect().center())
    assert (after - target).manhattanLength() < (before - target).manhattanLength()
    assert grid.minimap.grab().width() == grid.minimap.SIZE


def test_dropping_files_on_the_grid(qtbot, window, tmp_path):
    from PySide6.QtCore import QMimeData, QUrl
    from PySide6.QtGui import QDropEvent
    from PIL import Image
    pano = tmp_path / "dropped.png"
    Image.fromarray(np.zeros((64, 128, 3), np.uint8)).save(pano)
    mime = QMimeData()
    mime.setUrls([QUrl.fromLocalFile(str(pano))])
    event = QDropEvent(QPointF(50, 50), Qt.CopyAction, mime, Qt.LeftButton, Qt.NoModifier)
    window.grid.dropEvent(event)
    assert any(s.title == "dropped" for s in window.world.scenes.values())
    window.undo_stack.undo()
    assert not any(s.title == "dropped" for s in window.world.scenes.values())


def test_grow_in_one_job_and_one_undo_step(qtbot, window):
    job = window.spawner.grow("s1", 1)
    wait_jobs(qtbot, window)
    assert job.state == JobState.FINISHED
    assert len(window.world.scenes) == 5 and window.undo_stack.count() == 1
    cells = {s.cell for s in window.world.scenes.values()}
    assert cells == {(0, 0), (0, -1), (1, 0), (0, 1), (-1, 0)}
    assert all(("s1", s) in window.world.links for s in window.world.scenes if s != "s1")
    window.undo_stack.undo()
    assert set(window.world.scenes) == {"s1"} and not window.world.links
    assert window.spawner.grow("s1", 0) is None


def edit_then_crash(qtbot, folder, path, title):
    """A window that opened `path`, renamed s3 to `title`, autosaved and then crashed (the
    kernel drops a dead process's lock): the recovery file is left in `folder`."""
    crashed = MainWindow(dialogs=ScriptedDialogs(), recovery_folder=folder)
    qtbot.addWidget(crashed)
    assert crashed.session.open(path)
    crashed.rename("s3", title)
    crashed.session.autosave()
    crashed.session.wait_for_autosave()
    qtbot.waitUntil(lambda: not crashed.session.autosaver.busy, timeout=5000)
    crashed.document.lock.release()
    return crashed


def test_autosave_of_an_opened_file_copies_it_and_recovers(qtbot, tmp_path, small_world):
    from editor.world import document
    path = tmp_path / "opened.world"
    document.save_world(small_world, path).close()
    folder = tmp_path / "recovery"
    original = path.read_bytes()
    crashed = edit_then_crash(qtbot, folder, path, "Renamed before the crash")
    assert path.read_bytes() == original  # autosave never touches the user's file
    fresh = MainWindow(dialogs=ScriptedDialogs(), recovery_folder=folder)
    qtbot.addWidget(fresh)
    assert fresh.session.offer_recovery()
    assert fresh.world.scenes["s3"].title == "Renamed before the crash"
    assert fresh.path == path  # saving goes back to the original file
    # Lazily loaded images came through the copy.
    assert fresh.world.scenes["s2"].panorama.get().shape == (128, 256, 3)
    assert fresh.session.save()
    again, doc = document.open_world(path)
    assert again.scenes["s3"].title == "Renamed before the crash"
    doc.close()
    fresh.close()
    crashed.jobs.shutdown(), crashed.previews.shutdown(), crashed.session.autosaver.jobs.shutdown()


def test_the_direction_dial_starts_at_north(qtbot):
    from editor.qt.inspector import SpawnPanel
    panel = SpawnPanel()
    qtbot.addWidget(panel)
    assert panel.yaw == 0.0 and panel.dial.value() == 180  # QDial's 180 is at the top
    panel.set_yaw(90.0)
    assert panel.dial.value() == 270


def test_a_world_open_elsewhere_opens_read_only(qtbot, window, tmp_path, small_world):
    from editor.world import document
    from editor.world.world_lock import WorldLock
    path = tmp_path / "shared.world"
    document.save_world(small_world, path).close()
    other = WorldLock(path, "unroll grow").acquire(0)  # another process is changing it
    try:
        assert window.session.open(path)
        title, text = window.dialogs_script.errors[-1]
        assert title == "Opened read-only" and "unroll grow" in text
        assert window.document.read_only and "[read-only]" in window.windowTitle()
        window.rename("s2", "mine")
        copy = tmp_path / "mine.world"
        window.dialogs_script.paths = [str(copy)]
        assert window.session.save()  # goes through Save As, never onto the locked file
        assert window.path == copy and not window.document.read_only
    finally:
        other.release()
    assert document.open_world(path)[0].scenes["s2"].title != "mine"
    assert document.open_world(copy)[0].scenes["s2"].title == "mine"
    # The editor holds the lock of the world it has open.
    with pytest.raises(Exception, match="Unroll editor"):
        document.open_world(copy, lock=True, timeout=0)


def test_recovered_work_never_silently_replaces_a_file_changed_since(qtbot, tmp_path,
                                                                     small_world):
    from editor.world import document
    path = tmp_path / "shared.world"
    document.save_world(small_world, path).close()
    folder = tmp_path / "recovery"
    crashed = edit_then_crash(qtbot, folder, path, "Mine")
    world, doc = document.open_world(path, lock=True)  # meanwhile another program changes it
    world.update_scene("s2", title="Theirs")
    doc.save(world)
    doc.close()
    dialogs = ScriptedDialogs()
    fresh = MainWindow(dialogs=dialogs, recovery_folder=folder)
    qtbot.addWidget(fresh)
    assert fresh.session.offer_recovery()
    dialogs.confirm_answer = False  # "No": keep their file, save ours elsewhere
    dialogs.paths = [str(tmp_path / "mine.world")]
    assert fresh.session.save()
    assert "The file changed since" in dialogs.confirms
    theirs, doc = document.open_world(path)
    doc.close()
    assert theirs.scenes["s2"].title == "Theirs" and theirs.scenes["s3"].title != "Mine"
    assert fresh.path == tmp_path / "mine.world"
    crashed.jobs.shutdown(), crashed.previews.shutdown(), crashed.session.autosaver.jobs.shutdown()
    crashed._closed = True


def _classical(window):
    window.spawn_panel.backend.setCurrentText("classical")


def test_a_spawn_into_a_taken_cell_asks_and_makes_a_new_version(qtbot, window):
    _classical(window)
    window.spawner.spawn("s1", 90.0, 0.3)
    wait_jobs(qtbot, window)
    old = window.world.scene("s2").panorama
    window.dialogs_script.confirm_answer = False
    assert window.spawner.spawn("s1", 90.0, 0.3) is None
    assert window.dialogs_script.confirms[-1] == "Spawn"
    assert len(window.world.scenes) == 2 and not window.jobs.active()
    window.dialogs_script.confirm_answer = True
    assert window.spawner.spawn("s1", 90.0, 0.3) is not None
    assert not window.grid.placeholders  # the card is there already
    wait_jobs(qtbot, window)
    assert len(window.world.scenes) == 2
    assert window.world.scene("s2").panorama is not old
    window.undo_stack.undo()
    assert window.world.scene("s2").panorama is old


def test_spawns_are_fused_from_near_scenes_unless_the_panel_says_parent(qtbot, window):
    _classical(window)
    window.spawner.spawn("s1", 90.0, 0.3)
    wait_jobs(qtbot, window)
    window.spawner.spawn("s1", 0.0, 0.3)  # 0.42 from s2: within two steps
    wait_jobs(qtbot, window)
    assert [s["id"] for s in window.world.scene("s3").lineage.sources] == ["s1", "s2"]
    window.grid.select("s3")
    assert "fused from s1" in window.inspector.lineage.text()
    window.spawn_panel.sources.setCurrentText("parent")
    window.spawner.spawn("s1", 180.0, 0.3)
    wait_jobs(qtbot, window)
    assert window.world.scene("s4").lineage.sources == ()


def test_reheal_from_neighbours_is_a_version_to_keep_or_drop(qtbot, window):
    _classical(window)
    for yaw in (90.0, 0.0):
        window.spawner.spawn("s1", yaw, 0.3)
        wait_jobs(qtbot, window)
    window.grid.select("s2")
    old = window.world.scene("s2").panorama
    window.inspector.reheal.click()
    wait_jobs(qtbot, window)
    assert window.spawner.candidate("s2") is not None
    assert window.inspector.version_row.isVisibleTo(window.inspector)
    window.inspector.keep_old.click()
    assert window.world.scene("s2").panorama is old
    window.inspector.reheal.click()
    wait_jobs(qtbot, window)
    window.inspector.keep_new.click()
    scene = window.world.scene("s2")
    assert scene.panorama is not old and "s3" in [s["id"] for s in scene.lineage.sources]
    assert len(window.world.scenes) == 3
    window.undo_stack.undo()
    assert window.world.scene("s2").panorama is old


def test_a_panorama_dropped_on_an_empty_cell_stands_at_its_place(qtbot, window, tmp_path,
                                                                 small_demo_pano):
    from PIL import Image
    _classical(window)
    window.spawner.spawn("s1", 90.0, 0.3)
    wait_jobs(qtbot, window)
    photo = tmp_path / "photo.png"
    Image.fromarray(small_demo_pano[..., ::-1]).save(photo)
    window._import_files([str(photo)], (1, -1))  # north of s2
    scene = window.world.scene("s3")
    assert scene.cell == (1, -1) and scene.position == pytest.approx((0.3, 0.3))
    assert ("s3", "s2") in window.world.links and ("s2", "s3") in window.world.links
    window.dialogs_script.paths = [str(photo)]
    window.grid.addHereRequested.emit((0, -1))  # "Add panorama here…" on an empty cell
    assert window.world.scene("s4").position == pytest.approx((0.3, 0.0))
    assert {("s4", "s1"), ("s4", "s3")} <= set(window.world.links)
