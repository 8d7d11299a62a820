"""Menus and shortcuts as data (napari's `Action(id, title, callback, menus, keybindings)`).

`editor_actions(window)` lists every command of the editor once; `install` turns the
list into the menu bar and returns the QActions by id, so tests and the help text
can find them without walking menus.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from PySide6.QtGui import QAction, QKeySequence

EXPORTS = (("web", "Web tour (opens offline)…"), ("pannellum", "Pannellum tour…"),
           ("marzipano", "Marzipano tour…"))
MODEL_EXPORTS = (("glb", "3-D meshes (.glb)…"), ("ply", "Coloured points (.ply)…"))


@dataclass(frozen=True)
class Action:
    id: str
    menu: str                    # "File", "File/Export", …: where it goes
    text: str
    callback: Callable | None = None
    shortcut: object = None      # a QKeySequence.StandardKey or a string
    tip: str = ""
    checkable: bool = False
    make: Callable | None = None  # builds the QAction itself (undo/redo, dock toggles)
    separator_before: bool = False


def editor_actions(w) -> list[Action]:
    """Every command of the editor window `w` (its session, spawner and views)."""
    s, sp = w.session, w.spawner
    current = w.grid.current
    out = [
        Action("new_demo", "File", "New demo world", lambda: s.new_demo_world(),
               QKeySequence.New, "A new world on the procedural demo plaza"),
        Action("new_image", "File", "New from panorama…", s.new_from_image_dialog),
        Action("new_prompt", "File", "New from prompt…", w.new_from_prompt_dialog,
               tip="Generate the first panorama with a Stable Diffusion model (set one in the "
                   "spawn panel's Model field or UNROLL_DIFFUSION_MODEL)"),
        Action("open", "File", "&Open…", s.open_dialog, QKeySequence.Open),
        Action("save", "File", "&Save", s.save, QKeySequence.Save, separator_before=True),
        Action("save_as", "File", "Save &As…", s.save_as_dialog, QKeySequence.SaveAs),
        Action("import_images", "File", "&Import panorama…", s.import_dialog, "Ctrl+I",
               "Add panoramas as new unlinked scenes (or drop files on the grid)",
               separator_before=True),
        Action("import_tour", "File", "Import &tour…", s.import_tour_dialog,
               tip="A new world from a Pannellum tour, an Unroll web bundle or a Marzipano tour"),
    ]
    for fmt, label in EXPORTS:
        out.append(Action(f"export_{fmt}", "File/&Export", label,
                          lambda _=False, fmt=fmt: s.export_dialog(fmt)))
        out.append(Action(f"export_{fmt}_zip", "File/&Export", label.replace("…", " as .zip…"),
                          lambda _=False, fmt=fmt: s.export_dialog(fmt, as_zip=True)))
    for k, (fmt, label) in enumerate(MODEL_EXPORTS):
        out.append(Action(f"export_{fmt}", "File/&Export", label,
                          lambda _=False, fmt=fmt: s.export_dialog(fmt),
                          tip="The scenes with depth as textured meshes in world coordinates"
                          if fmt == "glb" else "The scenes with depth as coloured 3-D points",
                          separator_before=k == 0))
    out += [
        Action("quit", "File", "&Quit", w.close, QKeySequence.Quit, separator_before=True),
        Action("undo", "&Edit", "&Undo", make=lambda parent: _shortcut(
            s.undo_stack.createUndoAction(parent, "&Undo"), QKeySequence.Undo)),
        Action("redo", "&Edit", "&Redo", make=lambda parent: _shortcut(
            s.undo_stack.createRedoAction(parent, "&Redo"), QKeySequence.Redo)),
        Action("spawn", "&Edit", "&Spawn neighbour", lambda: sp.spawn_selected(current()),
               "Ctrl+Return", separator_before=True),
        Action("grow", "&Edit", "&Grow around selection…", lambda: sp.grow_dialog(current()),
               "Ctrl+Shift+G", "Fill the grid breadth-first around the selected scene "
               "(one undo step)"),
        Action("rename", "&Edit", "Re&name scene…", lambda: w.rename_dialog(current()), "F2"),
        Action("set_start", "&Edit", "Set as s&tart scene", lambda: w.set_start(current())),
        Action("delete", "&Edit", "&Delete scene", lambda: w.delete_scene(current())),
        Action("import_depth", "&Depth", "&Import depth…",
               lambda: w.depth.import_dialog(current()),
               tip="A depth file (.npy, .exr) for the selected scene: exact depth, e.g. a "
                   "render's"),
        Action("estimate_depth", "&Depth", "&Estimate depth…",
               lambda: w.depth.estimate_dialog(current()),
               tip="Run a depth model on the selected scene, aligned to its neighbours' "
                   "depth (an installed model, a file, or one to get)"),
        Action("estimate_depth_all", "&Depth", "Estimate depth for &all scenes…",
               w.depth.estimate_all_dialog,
               tip="Every scene without depth, nearest to known depth first, each aligned "
                   "to its neighbours (one undo step)"),
        Action("check_depth", "&Depth", "&Check depth against neighbours",
               lambda: w.depth.check_all(),
               tip="Measure how each scene's depth agrees with its neighbours' where both "
                   "see; a scene off by more than 10 % gets a badge in the grid"),
        Action("get_model", "&Depth", "&Get a model…", lambda: w.depth.get_model_dialog(),
               tip="Download a depth, inpainting or diffusion model from the catalogue",
               separator_before=True),
        Action("fit", "&View", "&Fit world in grid", w.grid.fit_all, "Ctrl+0"),
        Action("flat", "&View", "F&lat panorama", w.pano.set_flat, "Ctrl+L", checkable=True),
        Action("stretch", "&View", "&Stretch map overlay",
               lambda on: w.pano.set_overlays(stretch=on), "Ctrl+M", checkable=True),
        Action("gridlines", "&View", "&Yaw/pitch grid", lambda on: w.pano.set_overlays(grid=on),
               "Ctrl+G", checkable=True),
        Action("depth", "&View", "&Depth overlay", lambda on: w.pano.set_overlays(depth=on),
               "Ctrl+D", "The scene's depth as colour: red near, blue far (a legend shows the "
               "scale)", checkable=True),
        Action("compare", "&View", "&Compare distorted / restored…",
               lambda: w.compare(current()), "Ctrl+K"),
        Action("inspector_dock", "&View", "Inspector", separator_before=True,
               make=lambda parent: w.inspector_dock.toggleViewAction()),
        Action("jobs_dock", "&View", "Jobs", make=lambda parent: w.jobs_dock.toggleViewAction()),
        Action("help", "&Help", "&Keys and mouse", w.show_help, QKeySequence.HelpContents),
        Action("about", "&Help", "&About Unroll", w.show_about),
    ]
    return out


def _shortcut(action: QAction, key) -> QAction:
    action.setShortcut(key)
    return action


def install(window, actions: list[Action]) -> dict[str, QAction]:
    """Build the menu bar of `window` from `actions`; the QActions by id."""
    menus, made = {}, {}

    def menu(path: str):
        if path not in menus:
            parent, _, name = path.rpartition("/")
            holder = menu(parent) if parent else window.menuBar()
            menus[path] = holder.addMenu(name if "&" in name else f"&{name}")
        return menus[path]

    for spec in actions:
        m = menu(spec.menu)
        if spec.separator_before:
            m.addSeparator()
        if spec.make is not None:
            action = spec.make(window)
        else:
            action = QAction(spec.text, window)
            action.setCheckable(spec.checkable)
            action.triggered.connect(spec.callback)
        if spec.shortcut is not None:
            action.setShortcut(spec.shortcut)
        if spec.tip:
            action.setStatusTip(spec.tip)
        m.addAction(action)
        made[spec.id] = action
    return made
