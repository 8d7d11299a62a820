"""What a grow in the editor asks: how many rings of neighbours, and how many spawns at
once (kept as the `grow/workers` setting; 0 is automatic). It only chooses; the spawn
controller grows."""

from __future__ import annotations

import os

from PySide6.QtWidgets import QDialog, QDialogButtonBox, QFormLayout, QLabel, QSpinBox


class GrowDialog(QDialog):
    """`workers`: the setting (0: automatic, which means `automatic` spawns at once)."""

    def __init__(self, rings: int, workers: int, automatic: int, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Grow")
        form = QFormLayout(self)
        self.rings = QSpinBox()
        self.rings.setRange(1, 6)
        self.rings.setValue(rings)
        self.rings.setToolTip("Every missing cell within this many 4-neighbour moves")
        form.addRow("Rings of neighbours", self.rings)
        self.workers = QSpinBox()
        self.workers.setRange(0, max(os.cpu_count() or 1, workers, 1) * 2)
        self.workers.setSpecialValueText(f"automatic ({automatic})")
        self.workers.setValue(workers)
        self.workers.setToolTip("Worker processes, each making one scene at a time. "
                                "Automatic: one per core, one for diffusion (its GPU).")
        form.addRow("Spawns at once", self.workers)
        note = QLabel("Each spawn at once needs its own memory (about 0.5 GB at 1024) and "
                      "a core; more than the cores only queues them.")
        note.setWordWrap(True)
        note.setStyleSheet("color: gray;")
        form.addRow(note)
        buttons = QDialogButtonBox(QDialogButtonBox.Cancel)
        self.ok = buttons.addButton("Grow", QDialogButtonBox.AcceptRole)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        form.addRow(buttons)

    def answer(self) -> tuple[int, int]:
        return self.rings.value(), self.workers.value()
