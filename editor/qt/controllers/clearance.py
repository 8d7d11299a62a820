"""The free distance around the selected scene, for the spawn panel's dial.

Measured from the scene's depth in a view job (decoding a depth and reading it for every
direction takes tens of milliseconds at 2048 px) and kept per scene until its depth or the
world's camera height changes: turning the dial only reads the 360 distances.
"""

from __future__ import annotations

import logging

from PySide6.QtCore import QObject

from ...geometry.clearance import Clearance, clearance
from ...base.errors import UnrollError

log = logging.getLogger(__name__)

NO_DEPTH = "Free ahead: unknown (the scene has no depth)"
MEASURING = "Free ahead: measuring…"
KEPT = 512


class ClearanceController(QObject):
    """Shows the selected scene's `Clearance` on the spawn panel (`show(sid)`, connected to
    the grid's selection)."""

    def __init__(self, session, view_jobs, panel, parent=None):
        super().__init__(parent)
        self.session, self.view_jobs, self.panel = session, view_jobs, panel
        self.current: str | None = None
        # (scene id, its depth's token, the camera height) → the clearance measured; a few
        # kilobytes each, the oldest dropped past KEPT (an undo finds the last depth's)
        self._measured: dict[tuple[str, int, float], Clearance | None] = {}
        self._asked: set[tuple[str, int, float]] = set()   # being measured
        session.worldReplaced.connect(lambda _: self._measured.clear())
        # Every change goes through the undo stack: a new depth or camera height (or their
        # undo) is measured again, anything else is read from what is kept.
        session.undo_stack.indexChanged.connect(lambda _: self.show(self.current))

    def show(self, sid: str | None) -> None:
        self.current = sid
        scene = self.session.world.scenes.get(sid) if sid else None
        if scene is None:
            self.panel.set_clearance(None)
            return
        if scene.depth is None:
            self.panel.set_clearance(None, NO_DEPTH)
            return
        depth, height = scene.depth, self.session.world.camera_height
        key = (scene.id, depth.token, height)
        if key in self._measured:
            self._shown(self._measured[key])
            return
        self.panel.set_clearance(None, MEASURING)
        if key in self._asked:
            return
        self._asked.add(key)

        def run(progress, cancel):
            try:
                return clearance(depth.get(), height)
            except (UnrollError, OSError) as exc:   # an unreadable depth: nothing to say
                log.warning("cannot measure the free distance around %s: %s", sid, exc)
                return None

        def done(result):
            self._asked.discard(key)
            self._measured[key] = result
            while len(self._measured) > KEPT:
                del self._measured[next(iter(self._measured))]
            if self.current == scene.id:
                self.show(scene.id)   # this result, unless the depth changed meanwhile

        self.view_jobs.submit(f"Free distance around {scene.title}", run, kind="view",
                              on_done=done)

    def _shown(self, result: Clearance | None) -> None:
        self.panel.set_clearance(result, "" if result is not None else NO_DEPTH)
