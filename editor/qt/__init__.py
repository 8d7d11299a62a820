"""The Qt layer: the window, its controllers, undo commands, jobs, panels and dialogs (`editor/grid_view.py` and `pano_view.py` beside it)."""
