"""Scene depth in the editor: import a depth file for a scene, estimate it with a depth
model (an installed one by name, a file, or one got from the catalogue first) for a scene
or for every scene without depth, in jobs. Changes go through the session's undo stack
(all scenes of an estimate are one step); questions through dialogs."""

from __future__ import annotations

import os
from typing import Callable

from PySide6.QtCore import QObject, Signal

from ...restoration import catalogue, hub, model_store
from ...restoration.restore import RestoreError
from ...world import depth
from ...world.model import ImageRef
from ..commands import UpdateSceneCommand, UpdateScenesCommand
from ..models_dialog import CHOOSE_FILE, GET_MODEL

DEPTH_FILTER = "Depth (*.npy *.exr)"
MODEL_FILTER = "ONNX depth models (*.onnx)"


class DepthController(QObject):
    message = Signal(str)

    def __init__(self, session, jobs, dialogs, parent=None):
        super().__init__(parent)
        self.session, self.jobs, self.dialogs = session, jobs, dialogs

    # -- import ----------------------------------------------------------------------------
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

    # -- choosing a model --------------------------------------------------------------------
    def choose_model(self, then: Callable[[str], object]) -> None:
        """Ask which depth model (installed, a file, or get one first), then `then(spec)`."""
        models = [(m.name, m.contract) for m in model_store.installed() if m.task == "depth"]
        answer = self.dialogs.choose_depth_model(models, os.environ.get("UNROLL_DEPTH_MODEL"))
        if answer == GET_MODEL:
            self.get_model_dialog("depth", then)
        elif answer == CHOOSE_FILE:
            path = self.dialogs.open_path("Depth model (ONNX)", MODEL_FILTER)
            if path:
                then(path)
        elif answer:
            then(answer)

    def get_model_dialog(self, task: str | None = None,
                         then: Callable[[str], object] | None = None) -> None:
        installed = {m.name for m in model_store.installed()}
        name = self.dialogs.choose_catalogue_entry(catalogue.CATALOGUE, installed, task)
        if name:
            self.get_model(name, then)

    def get_model(self, name: str, then: Callable[[str], object] | None = None):
        """Download and install catalogue entry `name` in a job (progress and cancel in the
        Jobs panel); `then(name)` once it is installed."""
        try:
            hashes = self._hashes_for(name)
            if hashes is None:
                return None   # the user did not give the SHA-256 asked for
            request = hub.catalogue_request(name, hashes)
        except RestoreError as exc:
            self.dialogs.error("Cannot get this model", str(exc))
            return None
        if not request.commercial and not self.dialogs.confirm(
                "Licence", f"{name} is under the {request.licence}, which does not allow "
                f"commercial use (https://huggingface.co/{request.repo}). Accept it and "
                "download?"):
            return None

        def run(progress, cancel):
            def kilobytes(done, total):   # a progress bar holds 32-bit numbers
                progress(done // 1024, total // 1024)
            return hub.install(request, kilobytes, cancel, accept_licence=True)[0]

        def done(model):
            self.message.emit(f"{model.name} installed ({model.contract})")
            if then is not None:
                then(model.name)

        return self.jobs.submit(f"Get {name}", run, kind="download", on_done=done,
                                scoped=False)

    def _hashes_for(self, name: str) -> dict[str, str] | None:
        """The SHA-256 the catalogue does not pin, asked for (one-file models only)."""
        found = catalogue.entry(name)
        if found is None or found.pinned:
            return {}
        if found.folder or len(found.files) != 1:
            raise hub.HubError(f"{name} is a folder of files whose SHA-256s the catalogue "
                               "does not pin; install it from the command line, giving each "
                               "(see the README's Models section)")
        answer = self.dialogs.text(
            "SHA-256", f"The catalogue pins no SHA-256 for {found.files[0].path}. Paste the "
            "one the hub's file page shows:", "")
        return {"": answer.strip()} if answer else None

    # -- estimating --------------------------------------------------------------------------
    def estimate_dialog(self, sid: str | None) -> None:
        if sid and sid in self.session.world.scenes:
            self.choose_model(lambda spec: self.estimate(sid, spec))

    def estimate_all_dialog(self) -> None:
        from ...ops import world_depth
        if not world_depth.plan(self.session.world):
            self.dialogs.information("Estimate depth", "Every scene already has depth.")
            return
        self.choose_model(self.estimate_all)

    def _load(self, spec):
        from ...restoration.depth_model import load_depth_model
        try:
            return load_depth_model(spec)
        except RestoreError as exc:
            self.dialogs.error("Cannot use this depth model", str(exc))
            return None

    def estimate(self, sid: str, spec):
        """Estimate one scene's depth (aligned to its neighbours') in a job; one undo
        step when it is done."""
        return self._estimate([sid], spec, f"Estimate depth of "
                              f"{self.session.world.scene(sid).title}")

    def estimate_all(self, spec):
        """Every scene without depth, in a job; one undo step for all of them."""
        from ...ops import world_depth
        order = world_depth.plan(self.session.world)
        return self._estimate(order, spec, f"Estimate depth of {len(order)} scene(s)")

    def _estimate(self, order: list[str], spec, title: str):
        from ...ops import world_depth
        model = self._load(spec)
        if model is None or not order:
            return None
        snapshot = self.session.world.copy_structure()
        height = snapshot.camera_height
        name = os.path.basename(os.fspath(spec))

        def run(progress, cancel):
            return world_depth.estimate_world(snapshot, model, order, height, progress, cancel)

        def done(results):
            world = self.session.world
            kept = [r for r in results if r.id in world.scenes]
            if not kept:
                return
            updates = []
            for r in kept:
                lineage = world_depth.with_check(world.scene(r.id).lineage, r, name)
                updates.append((r.id, {"depth": ImageRef(r.depth), "depth_origin": "estimated",
                                       "lineage": lineage}))
            self.session.push(UpdateScenesCommand(world, title, updates))
            titles = ", ".join(world.scene(r.id).title for r in kept[:3])
            self.message.emit(f"Depth estimated for {titles}"
                              f"{' and more' if len(kept) > 3 else ''} ({model.describe()})")

        return self.jobs.submit(title, run, kind="depth", on_done=done)

    # -- checking ----------------------------------------------------------------------------
    def check_all(self):
        """Every scene's depth measured against its neighbours' again (`unroll depth
        --check`), in a job; one undo step. Those past the limit get the grid's badge."""
        from ...ops import world_depth
        snapshot = self.session.world.copy_structure()
        ids = [s.id for s in snapshot.scenes.values() if s.depth is not None]
        if not ids:
            self.dialogs.information("Check depth", "No scene has depth to check.")
            return None

        def run(progress, cancel):
            measured = {}
            for k, sid in enumerate(ids):
                measured[sid] = world_depth.measure(snapshot, sid, cancel)
                progress(k + 1, len(ids))
            return measured

        def done(measured):
            world = self.session.world
            # a scene deleted or given another depth meanwhile keeps what it had
            same = [sid for sid in measured if sid in world.scenes
                    and world.scene(sid).depth is snapshot.scene(sid).depth]
            updates = [(sid, {"lineage": world_depth.checked(world.scene(sid).lineage,
                                                             measured[sid])}) for sid in same]
            if updates:
                self.session.push(UpdateScenesCommand(world, f"Check depth of {len(updates)} "
                                                      "scene(s)", updates))
            off = [world.scene(sid).title for sid in same
                   if world_depth.flagged(measured[sid]) is not None]
            self.message.emit(f"Depth disagrees with its neighbours in {', '.join(off)}" if off
                              else f"Depth checked: {len(same)} scene(s) agree with their "
                              "neighbours")

        return self.jobs.submit(f"Check depth of {len(ids)} scene(s)", run, kind="depth",
                                on_done=done)
