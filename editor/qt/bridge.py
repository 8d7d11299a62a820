"""Qt signals for the world model's events, so views can observe it the Qt way."""

from __future__ import annotations

from PySide6.QtCore import QObject, Signal

from ..world.model import World, WorldEvent


class WorldBridge(QObject):
    """Re-emits a `World`'s events as Qt signals (on the GUI thread, where edits happen)."""

    sceneAdded = Signal(str)
    sceneRemoved = Signal(str)
    sceneChanged = Signal(str, str)      # scene id, field
    linkAdded = Signal(str, str)
    linkRemoved = Signal(str, str)
    worldChanged = Signal(str)           # field
    changed = Signal()                   # any of the above

    def __init__(self, world: World, parent=None):
        super().__init__(parent)
        self.world = world
        self._unsubscribe = world.subscribe(self._on_event)

    def _on_event(self, e: WorldEvent) -> None:
        if e.kind == "scene_added":
            self.sceneAdded.emit(e.scene)
        elif e.kind == "scene_removed":
            self.sceneRemoved.emit(e.scene)
        elif e.kind == "scene_changed":
            self.sceneChanged.emit(e.scene, e.field)
        elif e.kind == "link_added":
            self.linkAdded.emit(*e.link)
        elif e.kind == "link_removed":
            self.linkRemoved.emit(*e.link)
        elif e.kind == "world_changed":
            self.worldChanged.emit(e.field)
        self.changed.emit()

    def detach(self) -> None:
        self._unsubscribe()
