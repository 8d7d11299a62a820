"""The question a 3-D export (glb, ply) asks when some scenes have no depth: stand them as
their floor proxy, or leave them out. It only chooses; the session exports."""

from __future__ import annotations

from PySide6.QtWidgets import QCheckBox, QDialog, QDialogButtonBox, QLabel, QVBoxLayout

PROXIES_LABEL = "Stand scenes without depth as their floor proxy"


class SurfaceExportDialog(QDialog):
    """`missing`: the titles of the scenes without depth, of `total` scenes. Checked at
    first when no scene has depth (else the export would be empty, so it cannot go
    unchecked then)."""

    def __init__(self, fmt: str, missing: list[str], total: int, parent=None):
        super().__init__(parent)
        self.setWindowTitle(f"Export {fmt}")
        none_has_depth = len(missing) == total
        layout = QVBoxLayout(self)
        shown = ", ".join(f"“{t}”" for t in missing[:5]) + (" …" if len(missing) > 5 else "")
        intro = QLabel(
            "No scene has depth to build a surface from." if none_has_depth else
            f"{len(missing)} of {total} scenes have no depth ({shown}): without it they are "
            "left out.")
        intro.setWordWrap(True)
        layout.addWidget(intro)
        self.proxies = QCheckBox(PROXIES_LABEL)
        self.proxies.setToolTip("The floor each is warped through: a bowl (the unit sphere "
                                "cut by the floor at the camera height) textured with its "
                                "panorama, where a scene with depth has its own surface")
        self.proxies.setChecked(none_has_depth)
        layout.addWidget(self.proxies)
        self.note = QLabel("Without depth or proxies there is nothing to export.")
        self.note.setStyleSheet("color: gray;")
        layout.addWidget(self.note)
        buttons = QDialogButtonBox(QDialogButtonBox.Cancel)
        self.ok = buttons.addButton("Export", QDialogButtonBox.AcceptRole)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        layout.addWidget(buttons)

        def allowed(checked: bool) -> None:
            self.ok.setEnabled(checked or not none_has_depth)
            self.note.setVisible(none_has_depth and not checked)

        self.proxies.toggled.connect(allowed)
        allowed(self.proxies.isChecked())
