"""What a new user met (issue 21), held in the editor: one grid spacing, the "+" cell's
menu, words instead of ids, settings kept per world, links counted once."""

import sqlite3

import pytest

pytest.importorskip("PySide6")

from editor.ops import spawn  # noqa: E402
from editor.qt.inspector import SpawnPanel, WorldPanel  # noqa: E402
from editor.qt.status import status_text  # noqa: E402
from editor.world import document  # noqa: E402
from editor.ops import worlds  # noqa: E402
from editor.qt.app import MainWindow  # noqa: E402
from tests.qt.test_gui import ScriptedDialogs, wait_jobs  # noqa: E402


@pytest.fixture
def window(qtbot, tmp_path, small_demo_pano):
    dialogs = ScriptedDialogs()
    w = MainWindow(dialogs=dialogs, recovery_folder=tmp_path / "recovery")
    qtbot.addWidget(w)
    w.resize(1200, 800)
    w.show()
    w.session.set_world(worlds.world_from_panorama(small_demo_pano, "Newcomer", "a plaza",
                                                   "test"), modified=True)
    w.dialogs_script = dialogs
    w.session.tours.open_url = lambda url: None  # "Open in browser" opens nothing here
    yield w
    dialogs.save_answer = "discard"
    w.close()


def test_the_step_box_follows_the_grid_spacing_for_cardinal_directions(qtbot):
    panel = SpawnPanel()
    qtbot.addWidget(panel)
    panel.step.setValue(0.6)
    panel.set_grid_spacing(0.35)              # facing north (yaw 0): one cell's step
    assert panel.step.value() == pytest.approx(0.35)
    assert "Onto the grid" in panel.grid_note.text()
    panel.set_yaw(30.0)
    panel.step.setValue(0.5)                  # another direction keeps the user's step
    assert "Off-grid" in panel.grid_note.text()
    panel.set_yaw(90.0)                       # turning east: back to the spacing
    assert panel.step.value() == pytest.approx(0.35)
    panel.step.setValue(0.6)                  # a cardinal step of another length: off-grid
    assert panel.grid_note.text() == "Off-grid: the grid spacing is 0.35"


def test_the_first_grid_spawn_sets_the_spacing_and_its_undo_clears_it(qtbot, window):
    window.spawn_panel.step.setValue(0.4)
    window.spawner.spawn_towards("s1", 90.0, 1.0, (1, 0))
    wait_jobs(qtbot, window)
    assert window.world.grid_spacing == pytest.approx(0.4)
    assert window.world_panel.spacing.value() == pytest.approx(0.4)
    assert not window.world_panel.spacing.isEnabled()  # scenes stand that far apart now
    window.spawn_panel.step.setValue(0.7)      # the panel's step no longer sizes a cell
    window.spawner.spawn_towards("s1", 0.0, 1.0, (0, -1))
    wait_jobs(qtbot, window)
    north = window.world.scene("s3")
    assert north.cell == (0, -1) and north.lineage.step == pytest.approx(0.4)
    window.undo_stack.undo()
    window.undo_stack.undo()
    assert window.world.grid_spacing is None and window.world_panel.spacing.isEnabled()


def test_the_world_panel_sets_the_spacing_while_no_grid_uses_it(qtbot):
    panel = WorldPanel()
    qtbot.addWidget(panel)
    asked = []
    panel.changeRequested.connect(asked.append)
    panel.spacing.setValue(0.45)
    panel.spacing.editingFinished.emit()
    assert asked == [{"grid_spacing": 0.45}]


def test_an_old_world_says_once_which_scenes_left_the_grid(qtbot, window, tmp_path):
    world = window.world
    for yaw, step in ((0.0, 0.35), (90.0, 0.6), (270.0, 0.6)):
        world.grid_spacing = None
        request = spawn.SpawnRequest("s1", yaw, step)
        spawn.apply_spawn(world, spawn.prepare_spawn(world, request).run(), True)
    path = tmp_path / "old.world"
    document.save_world(world, path).close()
    with sqlite3.connect(path) as conn:
        conn.execute("DELETE FROM meta WHERE key = 'grid_spacing'")
    assert window.session.open(path)
    (title, text), = window.dialogs_script.infos
    assert "“Start → N” stands at other distances" in text and "0.6" in text
    assert window.session.is_modified()
    assert window.session.save()
    window.dialogs_script.infos.clear()
    assert window.session.open(path) and window.dialogs_script.infos == []


def test_the_status_bar_counts_a_two_way_link_once(qtbot, window):
    window.spawner.spawn_towards("s1", 90.0, 1.0, (1, 0))
    wait_jobs(qtbot, window)
    assert len(window.world.links) == 2
    assert status_text(window.world) == "2 scenes, 1 link"
    assert window.status.text() == "2 scenes, 1 link"


@pytest.fixture
def menus(window):
    """The grid's menus record their entries instead of blocking on exec."""
    shown = []
    window.grid.show_menu = lambda menu, pos: shown.append([a.text() for a in menu.actions()])
    return shown


def view_point(grid, cell):
    from editor.grid_view import cell_to_pos
    return grid.mapFromScene(cell_to_pos(cell))


def test_right_clicking_a_plus_cell_opens_a_menu_and_spawns_nothing(qtbot, window, menus):
    from PySide6.QtCore import Qt
    from PySide6.QtGui import QContextMenuEvent
    from PySide6.QtWidgets import QApplication
    grid = window.grid
    grid.select("s1")
    grid.centerOn(0, 0)
    at = view_point(grid, (1, 0))
    qtbot.mouseClick(grid.viewport(), Qt.RightButton, pos=at)
    QApplication.sendEvent(grid.viewport(), QContextMenuEvent(
        QContextMenuEvent.Mouse, at, grid.viewport().mapToGlobal(at)))
    assert not window.jobs.jobs                     # no spawn started by the right button
    assert menus[-1] == ["Spawn here from “Start” (east, step 0.35)", "Add panorama here…"]


def test_the_plus_cell_menu_spawns_or_adds_a_panorama_there(qtbot, window):
    from editor.qt.grid_menus import ghost_menu
    window.grid.select("s1")
    spawn_here, add_here = ghost_menu(window.grid, "s1", (0, 1)).actions()
    with qtbot.waitSignal(window.grid.addHereRequested) as asked:
        add_here.trigger()
    assert asked.args == [(0, 1)]
    spawn_here.trigger()
    wait_jobs(qtbot, window)
    assert window.world.scene("s2").cell == (0, 1)


def test_holding_alt_shows_the_off_grid_step_and_a_click_keeps_the_selection(qtbot, window):
    from PySide6.QtCore import QPoint, Qt
    grid = window.grid
    grid.select("s1")
    grid.centerOn(0, 0)
    origin = grid.mapFromScene(0, 0)
    at = origin + QPoint(120, -120)            # north-east, 1.06 cells at 100 % zoom
    scale = grid.transform().m11()
    hints = []
    grid.hintChanged.connect(hints.append)
    grid.aim.follow(at, Qt.AltModifier)
    step = 0.35 * (2 ** 0.5 * 120 / scale) / 160
    assert hints[-1] == f"Alt+click spawns off-grid from “Start”: yaw 45°, step {step:.2f}"
    assert window.statusBar().currentMessage() == hints[-1]
    with qtbot.waitSignal(grid.spawnRequested) as sig:
        qtbot.mouseClick(grid.viewport(), Qt.LeftButton, Qt.AltModifier, at)
    assert sig.args[0] == "s1" and sig.args[1] == pytest.approx(45.0, abs=0.5)
    assert grid.current() == "s1"               # the selection stays
    assert hints[-1] == "" and window.statusBar().currentMessage() == ""
    wait_jobs(qtbot, window)
    assert window.world.scene("s2").cell is None  # off-grid


def test_messages_are_sentences_without_class_names():
    from editor.base.errors import WorldError
    from editor.qt.wording import failure, sentence
    assert sentence("cell (1, 0) is taken by “Plaza”") == "Cell (1, 0) is taken by “Plaza”."
    assert failure(WorldError("no scene stands near")) == "No scene stands near."
    assert failure(FileNotFoundError(2, "No such file or directory", "/x/p.jpg")) == \
        "/x/p.jpg: No such file or directory."
    bug = failure(KeyError("s9"))
    assert "KeyError" not in bug and bug.startswith("Something went wrong inside Unroll")


def test_a_failed_job_says_what_went_wrong_without_the_exception_class(qtbot, window):
    from editor.tours import ExportError

    def run(progress, cancel):
        raise ExportError("the folder is read-only")

    job = window.jobs.submit("Export", run)
    wait_jobs(qtbot, window)
    assert job.error == "The folder is read-only."
    title, text = window.dialogs_script.errors[-1]
    assert "ExportError" not in text and "The folder is read-only." in text


def test_a_spawn_through_missing_depth_names_the_scene_by_title(qtbot, window):
    window.spawn_panel.proxy.setCurrentText("depth")
    window.spawner.spawn("s1", 90.0, 0.35)
    title, text = window.dialogs_script.errors[-1]
    assert text == ("“Start” has no depth: import or estimate it, or use the floor or sphere "
                    "proxy.")


def test_a_re_heal_with_nothing_near_names_the_scene_by_title(qtbot, window):
    window.spawner.reheal("s1")
    title, text = window.dialogs_script.errors[-1]
    assert text.startswith("No scene stands within") and "of “Start” to re-heal" in text


def test_a_surface_export_of_a_world_without_depth_offers_the_floor_instead(qtbot, window,
                                                                            tmp_path):
    window.dialogs_script.proxies_answer = None          # the dialog cancelled
    assert window.session.export(tmp_path / "w.glb", "glb") is None
    assert window.dialogs_script.proxies_asked[-1] == ("glb", ["Start"], 1)
    assert not (tmp_path / "w.glb").exists()
    window.dialogs_script.proxies_answer = "default"     # its box checked: no scene has depth
    window.session.export(tmp_path / "w.glb", "glb")
    wait_jobs(qtbot, window, 60000)
    assert (tmp_path / "w.glb").stat().st_size > 0
    assert all("--" not in text for _, text in window.dialogs_script.errors)


def test_spawn_settings_are_kept_per_world(qtbot, window, tmp_path):
    panel = window.spawn_panel
    panel.set_yaw(45.0)  # off the grid's directions: the step is the user's
    panel.step.setValue(0.5)
    panel.proxy.setCurrentText("sphere")
    panel.backend.setCurrentText("classical")
    first = tmp_path / "first.world"
    assert window.session.save_to(first)
    window.session.set_world(worlds.world_from_panorama(
        window.world.scene("s1").panorama.get(), "Other", "", "test"), modified=True)
    panel.step.setValue(0.2)
    panel.proxy.setCurrentText("floor")
    panel.backend.setCurrentText("none")
    window.dialogs_script.save_answer = "discard"
    assert window.session.open(first)
    assert (panel.step.value(), panel.proxy.currentText(), panel.backend.currentText()) == \
        (pytest.approx(0.5), "sphere", "classical")


def test_a_newly_opened_world_starts_with_an_empty_jobs_list(qtbot, window, tmp_path):
    window.spawner.spawn_towards("s1", 90.0, 1.0, (1, 0))
    wait_jobs(qtbot, window)
    assert window.jobs_panel.tree.topLevelItemCount() == 1
    path = tmp_path / "w.world"
    assert window.session.save_to(path)
    assert window.session.open(path)
    assert window.jobs_panel.tree.topLevelItemCount() == 0 and not window.jobs.jobs


def test_unsaved_changes_are_asked_about_before_the_file_picker(qtbot, window):
    asked = []
    window.dialogs_script.save_discard_cancel = lambda text: asked.append("save?") or "cancel"
    window.dialogs_script.open_path = lambda *a: asked.append("picker")
    for dialog in (window.session.open_dialog, window.session.new_from_image_dialog,
                   window.session.import_tour_dialog):
        asked.clear()
        dialog()
        assert asked == ["save?"], dialog.__name__  # cancelled: no picker at all
    del window.dialogs_script.save_discard_cancel, window.dialogs_script.open_path


def test_default_file_names_have_no_folder_in_them(qtbot, window):
    from editor.qt.wording import breakable_path, file_stem
    assert file_stem("Plaza / Night") == "Plaza - Night"
    assert file_stem(" /\\ ") == "world"
    window.world.set_title("Plaza / Night")
    names = []
    window.dialogs_script.save_path = lambda title, kind, name: names.append(name)
    window.session.export_dialog("web")
    window.session.save_as_dialog()
    assert names == ["Plaza - Night", "Plaza - Night.world"]
    assert breakable_path("/home/me/worlds/a.world") == \
        "/\u200bhome/\u200bme/\u200bworlds/\u200ba.world"


def test_an_export_offers_to_open_it_in_the_browser(qtbot, window, tmp_path):
    import urllib.request
    opened = []
    window.session.tours.open_url = opened.append
    window.session.export(tmp_path / "web", "web")
    wait_jobs(qtbot, window, 60000)
    assert window.dialogs_script.confirms[-1] == "Export finished"
    assert opened == [f"file://{tmp_path}/web/index.html"]
    window.session.export(tmp_path / "pano", "pannellum")
    wait_jobs(qtbot, window, 60000)
    url = opened[-1]
    assert url.startswith("http://127.0.0.1:")      # served: Pannellum loads images by URL
    with urllib.request.urlopen(url, timeout=10) as answer:
        assert b"pannellum" in answer.read()
    window.session.tours.shutdown()


def test_the_pannellum_tour_starts_looking_down_at_the_floor(small_world):
    from editor.tours.pannellum import FIRST_PITCH, pannellum_config
    config = pannellum_config(small_world)
    assert FIRST_PITCH < 0
    for scene in config["scenes"].values():
        assert scene["pitch"] == FIRST_PITCH
        assert all(spot["targetPitch"] == FIRST_PITCH for spot in scene["hotSpots"])


def test_a_card_says_on_hover_what_it_may_be_too_small_to_show(qtbot, window):
    from editor.qt.status import card_tooltip
    window.spawner.spawn_towards("s1", 90.0, 1.0, (1, 0))
    wait_jobs(qtbot, window)
    text = card_tooltip(window.world, "s2")
    assert text.startswith("<b>Start → E</b><br>cell 1, 0 · spawned from “Start”, yaw 90°")
    assert text.endswith("1 link")
    assert card_tooltip(window.world, "s1").endswith("1 link · start scene")


def test_a_running_spawn_s_placeholder_takes_its_cell_from_the_plus(qtbot, window):
    import time as clock
    from editor.restoration import restore

    class Slow:
        name = "slow-newcomer"

        def restore(self, image, stretch, settings, progress=None, cancel=None, holes=None):
            for _ in range(20):
                restore.check_cancel(cancel)
                clock.sleep(0.05)
            return image

    restore.register_backend("slow-newcomer", Slow)
    window.spawn_panel.backend.addItem("slow-newcomer")
    window.spawn_panel.backend.setCurrentText("slow-newcomer")
    window.grid.select("s1")
    window.spawner.spawn_towards("s1", 180.0, 1.0, (0, 1))
    placeholder, = window.grid.placeholders.values()
    assert placeholder.pending.cell == (0, 1)
    assert (0, 1) not in {g.cell for g in window.grid.ghosts}  # no "+" under "Spawning…"
    window.jobs.cancel_all()
    wait_jobs(qtbot, window)
