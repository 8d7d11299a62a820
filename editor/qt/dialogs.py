"""Every question the editor asks the user, in one place (tests script the answers)."""

from __future__ import annotations

import functools

from PySide6.QtWidgets import QApplication, QFileDialog, QInputDialog, QMessageBox

from .wording import sentence

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".tif", ".tiff", ".bmp")
IMAGE_FILTER = "Panoramas (*.jpg *.jpeg *.png *.webp *.tif *.tiff *.bmp);;All files (*)"
WORLD_FILTER = "Unroll worlds (*.world)"
MODEL_FILTER = "ONNX models (*.onnx)"


def _unless_quitting(answer):
    """Once the window is quitting (SIGTERM), ask nothing: give `answer` at once, so no new
    modal loop keeps the program from ending."""
    def wrap(method):
        @functools.wraps(method)
        def ask(self, *args, **kwargs):
            if getattr(self.parent, "quitting", False):
                return answer
            return method(self, *args, **kwargs)
        return ask
    return wrap


def close_modal_dialogs() -> None:
    """Close every open modal dialog, the innermost first: each runs an event loop of its
    own that QApplication.quit() does not end."""
    while (modal := QApplication.activeModalWidget()) is not None:
        modal.close()
        if QApplication.activeModalWidget() is modal:
            break  # one that refuses to close: QApplication.exit() still ends its loop


def install_excepthook() -> None:
    """An exception nobody caught is logged, printed and said in a box: the work stays open."""
    import logging
    import sys
    import traceback

    def hook(kind, value, tb):
        text = "".join(traceback.format_exception(kind, value, tb))
        logging.getLogger("editor.qt.app").error("unhandled exception:\n%s", text)
        sys.stderr.write(text)
        app = QApplication.instance()
        if app is not None and app.activeWindow() is not None:
            QMessageBox.critical(app.activeWindow(), "Unexpected error",
                                 f"{value}\n\nYour work is still open; please save it.")
    sys.excepthook = hook


class Dialogs:
    """Message boxes and file dialogs, parented to the window."""

    def __init__(self, parent):
        self.parent = parent

    @_unless_quitting(None)
    def error(self, title: str, text: str) -> None:
        QMessageBox.warning(self.parent, title, sentence(text))

    @_unless_quitting(False)
    def confirm(self, title: str, text: str) -> bool:
        return QMessageBox.question(self.parent, title, text) == QMessageBox.Yes

    @_unless_quitting("cancel")
    def save_discard_cancel(self, text: str) -> str:
        box = QMessageBox.question(self.parent, "Unsaved changes", text,
                                   QMessageBox.Save | QMessageBox.Discard | QMessageBox.Cancel)
        return {QMessageBox.Save: "save", QMessageBox.Discard: "discard"}.get(box, "cancel")

    @_unless_quitting(None)
    def open_path(self, title: str, filter: str) -> str | None:
        path, _ = QFileDialog.getOpenFileName(self.parent, title, "", filter)
        return path or None

    @_unless_quitting([])
    def open_paths(self, title: str, filter: str) -> list[str]:
        paths, _ = QFileDialog.getOpenFileNames(self.parent, title, "", filter)
        return paths

    @_unless_quitting(None)
    def folder(self, title: str) -> str | None:
        return QFileDialog.getExistingDirectory(self.parent, title) or None

    @_unless_quitting(None)
    def save_path(self, title: str, filter: str, suggestion: str = "") -> str | None:
        path, _ = QFileDialog.getSaveFileName(self.parent, title, suggestion, filter)
        return path or None

    @_unless_quitting(None)
    def surface_proxies(self, fmt: str, missing: list[str], total: int) -> bool | None:
        """A 3-D export where the scenes titled `missing` have no depth: stand them as
        their floor proxy (True) or leave them out (False); None: cancel (export_dialog)."""
        from .export_dialog import SurfaceExportDialog
        dialog = SurfaceExportDialog(fmt, missing, total, self.parent)
        return dialog.proxies.isChecked() if dialog.exec() else None

    @_unless_quitting(None)
    def grow(self, rings: int, workers: int, automatic: int) -> tuple[int, int] | None:
        """Rings and spawns at once (0: automatic) for a grow, or None (cancelled)."""
        from .grow_dialog import GrowDialog
        dialog = GrowDialog(rings, workers, automatic, self.parent)
        return dialog.answer() if dialog.exec() else None

    @_unless_quitting(None)
    def text(self, title: str, label: str, value: str) -> str | None:
        text, ok = QInputDialog.getText(self.parent, title, label, text=value)
        return text if ok else None

    @_unless_quitting(None)
    def integer(self, title: str, label: str, value: int, lo: int, hi: int) -> int | None:
        number, ok = QInputDialog.getInt(self.parent, title, label, value, lo, hi)
        return number if ok else None

    @_unless_quitting(None)
    def information(self, title: str, text: str) -> None:
        QMessageBox.information(self.parent, title, text)

    @_unless_quitting(None)
    def about(self, title: str, text: str) -> None:
        QMessageBox.about(self.parent, title, text)

    @_unless_quitting(None)
    def choose_depth_model(self, models: list[tuple[str, str]],
                           preferred: str | None = None) -> str | None:
        """An installed model's name, GET_MODEL, CHOOSE_FILE (models_dialog), or None."""
        from .models_dialog import DepthModelDialog
        dialog = DepthModelDialog(models, self.parent, preferred)
        return dialog.answer if dialog.exec() else None

    @_unless_quitting(None)
    def choose_catalogue_entry(self, entries, installed: set[str],
                               task: str | None = None) -> str | None:
        from .models_dialog import CatalogueDialog
        dialog = CatalogueDialog(entries, installed, self.parent, task)
        return dialog.answer if dialog.exec() else None
