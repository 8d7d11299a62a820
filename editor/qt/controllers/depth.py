"""Scene depth in the editor: import a depth file for a scene, or estimate it with a depth
model in a job. Changes go through the session's undo stack; questions through dialogs."""

from __future__ import annotations

import os

from PySide6.QtCore import QObject, Signal

from ...world import depth
from ..commands import UpdateSceneCommand
from ...world.model import ImageRef

DEPTH_FILTER = "Depth (*.npy *.exr)"
MODEL_FILTER = "ONNX depth models (*.onnx)"


class DepthController(QObject):
    message = Signal(str)

    def __init__(self, session, jobs, dialogs, parent=None):
        super().__init__(parent)
        self.session, self.jobs, self.dialogs = session, jobs, dialogs

    def import_dialog(self, sid: str | None) -> None:
        if sid and sid in self.session.world.scenes:
            path = self.dialogs.open_path("Import depth for the scene", DEPTH_FILTER)
            if path:
                self.import_depth(sid, path)

    def import_depth(self, sid: str, path) -> bool:
        scene = self.session.world.scene(sid)
        try:
            d = depth.load_depth(path, scene.panorama.get().shape)
        except depth.DepthFileError as exc:
            self.dialogs.error("Cannot use this depth", str(exc))
            return False
        return self.session.push(UpdateSceneCommand(self.session.world, sid, "Import depth",
                                                    depth=ImageRef(d), depth_origin="exact"))

    def estimate_dialog(self, sid: str | None) -> None:
        if not sid or sid not in self.session.world.scenes:
            return
        model = os.environ.get("UNROLL_DEPTH_MODEL") or self.dialogs.open_path(
            "Depth model (ONNX)", MODEL_FILTER)
        if model:
            self.estimate(sid, model)

    def estimate(self, sid: str, model_path):
        """Estimate the scene's depth in a job; one undo step when it is done."""
        from ...restoration.depth_model import DepthModelError, estimate_depth, load_depth_model
        try:
            model = load_depth_model(model_path)
        except DepthModelError as exc:
            self.dialogs.error("Cannot use this depth model", str(exc))
            return None
        scene = self.session.world.scene(sid)
        source, height = scene.panorama, self.session.world.camera_height

        def run(progress, cancel):
            return estimate_depth(model, source.get(), height, progress, cancel)

        def done(d):
            if sid in self.session.world.scenes:
                self.session.push(UpdateSceneCommand(self.session.world, sid, "Estimate depth",
                                                     depth=ImageRef(d),
                                                     depth_origin="estimated"))
                self.message.emit(f"Depth of {scene.title} estimated ({model.describe()})")

        return self.jobs.submit(f"Estimate depth of {scene.title}", run, kind="depth",
                                on_done=done)
