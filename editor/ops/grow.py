"""Growing a grid breadth-first (no Qt here): `plan_grow` lists the missing cells around a
scene, `grow_scenes` yields their spawns one by one from a snapshot, each fused with the
scenes within reach (existing ones and those of earlier rings the grow made:
`editor.ops.grow_plan`); `editor.ops.grow_runner` runs them side by side.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

from ..world.model import CARDINALS, World, WorldError
from ..restoration.restore import RestoreSettings, check_cancel
from .spawn import SpawnResult, place_spawn


@dataclass(frozen=True)
class GrowStep:
    parent_cell: tuple[int, int]
    cell: tuple[int, int]
    yaw: float
    ring: int = 1   # 4-neighbour moves from the centre (its parent is one ring nearer)


def plan_grow(world: World, start: str, rings: int) -> list[GrowStep]:
    """Missing cells within `rings` 4-neighbour moves of `start`, breadth first.

    Each step names the cell it grows from, which exists by the time it runs
    (either already, or made by an earlier step). Existing scenes are walked
    through, never replaced, so a plan made after an interruption resumes.
    """
    origin = world.scene(start)
    if origin.cell is None:
        raise WorldError(f"scene {start!r} is not on the grid; growing needs a grid cell")
    seen = {origin.cell}
    filled = {s.cell for s in world.scenes.values() if s.cell is not None}
    queue = deque([(origin.cell, 0)])
    steps = []
    while queue:
        cell, dist = queue.popleft()
        if dist == rings:
            continue
        for yaw, (dc, dr) in CARDINALS.items():
            nxt = (cell[0] + dc, cell[1] + dr)
            if nxt in seen:
                continue
            seen.add(nxt)
            if nxt not in filled:
                steps.append(GrowStep(cell, nxt, float(yaw), dist + 1))
            queue.append((nxt, dist + 1))
    return steps


def cell_label(cell) -> str:
    return f"@{cell[0]},{cell[1]}"


@dataclass(frozen=True)
class Grown:
    step: GrowStep
    result: SpawnResult

    def placed(self, world: World):
        """Into `world` as it is now: the parent found by its cell, sources made by the
        same grow named by theirs; None if the parent is gone or the cell taken."""
        parent = world.scene_at(self.step.parent_cell)
        if parent is None or world.scene_at(self.step.cell) is not None:
            return None
        ids = {cell_label(s.cell): s.id for s in world.scenes.values() if s.cell is not None}
        sources = tuple((ids.get(i, i), g, sh) for i, g, sh in self.result.sources)
        sources = ((parent.id, *sources[0][1:]), *sources[1:]) if sources else ()
        request = replace(self.result.request, parent=parent.id)
        check = dict(self.result.depth_check)
        if check.get("references"):   # named as its sources are
            named = {**ids, self.result.request.parent: parent.id}
            check["references"] = [named.get(i, i) for i in check["references"]]
        return place_spawn(world, replace(self.result, request=request, sources=sources,
                                          depth_check=check), grid_neighbours=True)


def grow_scenes(world: World, centre: str, rings: int, step: float, proxy: str = "sphere",
                camera_height: float | None = None, settings: RestoreSettings | None = None,
                progress=None, cancel=None, spawn_progress=None, sources: str = "parent",
                blocked: list[str] | None = None, fuses: str = "rings"):
    """Yield a `Grown` per missing cell within `rings` of `centre`, breadth first, one at a
    time in this process (`editor.ops.grow_runner` runs them side by side: the same scenes).

    Reads only the world's panoramas (as planned at the start), so it runs on a snapshot
    in a worker; the scenes it made feed the next steps as parents and, with
    `sources="near"`, as sources (those of earlier rings: `editor.ops.grow_plan`).
    """
    from .grow_plan import GrowSchedule   # (it builds on this module)
    schedule = GrowSchedule(world, centre, rings, step, proxy, camera_height,
                            settings or RestoreSettings(), sources, fuses,
                            blocked if blocked is not None else [])
    while tasks := schedule.ready():
        for task in tasks:
            check_cancel(cancel)
            schedule.finished(task.cell, task.run(spawn_progress, cancel))
            if progress:
                progress(schedule.settled_count, schedule.total)
            yield from schedule.placeable()
    yield from schedule.placeable()
