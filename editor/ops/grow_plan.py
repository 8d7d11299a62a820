"""A grow decided before it runs, so it makes the same world however many spawns run at
once (no Qt here).

A grow visits the missing cells breadth first (`grow.plan_grow`). With `sources="near"` a
spawn also fuses the scenes within reach; which of the grow's own scenes those may be is
read off the plan, never off what happens to have finished:

- `fuses="rings"` (the default): those of earlier rings. A cell waits for its parent and
  the earlier-ring cells within reach, so the cells of one ring run side by side;
- `fuses="made"`: every cell planned before it — the rule of the one-at-a-time grow
  before it ran in parallel (each cell waits for all of those within reach: little runs
  at once). Kept to measure what "rings" costs (benchmarks/bench_grow.py).

`GrowSchedule` hands out the cells whose waits are over as `SpawnTask`s — plain arrays and
frozen settings, which pickle to a worker process or a Ray task — takes their results in
any order, and gives them back for placing in the plan's order (the same scene ids too).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import fusion
from ..world.model import ImageRef, World, WorldError, offset
from ..world.spacing import TOLERANCE
from ..geometry.reprojection import WarpSettings
from ..restoration.restore import RestoreSettings
from .grow import GrowStep, Grown, cell_label, plan_grow
from .model_files import ModelFile, verified
from .spawn import SpawnRequest, SpawnResult, spawn_scene
from .world_depth import measure_views

FUSES = ("rings", "made")

Cell = tuple[int, int]


@dataclass(frozen=True)
class PlannedCell:
    step: GrowStep
    target: tuple[float, float]
    waits_for: tuple[Cell, ...]   # cells of this grow it needs settled before it runs


def plan_cells(world: World, centre: str, rings: int, step: float, sources: str = "parent",
               fuses: str = "rings") -> list[PlannedCell]:
    """`plan_grow`'s steps with where each lands and the cells it waits for: its parent
    (when the grow makes it) and, with `sources="near"`, those it may fuse (`fuses`)."""
    if fuses not in FUSES:
        raise WorldError(f"unknown fusion rule {fuses!r} (choose from {', '.join(FUSES)})")
    steps = plan_grow(world, centre, rings)
    where = {s.cell: s.position for s in world.scenes.values() if s.cell is not None}
    reach = fusion.reach_for(step) + 1e-9  # a superset of what `fusion.nearest` takes
    around = math.ceil(reach / step)        # grid cells within reach, each way
    planned: dict[Cell, PlannedCell] = {}   # in the plan's order
    for g in steps:
        if g.parent_cell not in where:
            raise WorldError(f"the grow's plan reaches {cell_label(g.cell)} before its parent")
        target = offset(where[g.parent_cell], g.yaw, step)
        where[g.cell] = target
        waits = [g.parent_cell] if g.parent_cell in planned else []
        if sources == "near":
            near = (planned.get((g.cell[0] + dc, g.cell[1] + dr))
                    for dc in range(-around, around + 1) for dr in range(-around, around + 1))
            waits += sorted(p.step.cell for p in near if p is not None
                            and p.step.cell != g.parent_cell
                            and (fuses == "made" or p.step.ring < g.ring)
                            and math.dist(p.target, target) <= reach)
        planned[g.cell] = PlannedCell(g, target, tuple(waits))
    return list(planned.values())


@dataclass(frozen=True)
class SpawnTask:
    """One cell's spawn as a worker gets it: everything by value (no world, no file)."""

    cell: Cell
    request: SpawnRequest
    origin: tuple[float, float]
    panorama: np.ndarray
    depth: np.ndarray | None
    # (id, position, panorama, depth) of every other source
    others: tuple[tuple[str, tuple[float, float], np.ndarray, np.ndarray | None], ...] = ()
    models: tuple[ModelFile, ...] = ()   # what the backend loads, named by SHA-256

    def run(self, progress=None, cancel=None) -> SpawnResult:
        settings = verified(self.models, self.request.settings)
        request = self.request if settings is self.request.settings else \
            replace(self.request, settings=settings)
        others = tuple(fusion.SourceView(i, p, ImageRef(a),
                                         ImageRef(d) if d is not None else None)
                       for i, p, a, d in self.others)
        result = spawn_scene(self.panorama, request, progress, cancel, self.depth, others,
                             self.origin)
        if result.depth is None:
            return result
        # Its depth checked against its sources' here, in the worker, not by the one
        # process that places every scene (the grow's bottleneck).
        parent = fusion.SourceView(request.parent, self.origin, ImageRef(self.panorama),
                                   ImageRef(self.depth) if self.depth is not None else None)
        check = measure_views(result.depth, offset(self.origin, request.yaw, request.step),
                              (parent, *others), cancel)
        return replace(result, depth_check=check)


def run_task(task: SpawnTask) -> SpawnResult:
    """A worker's whole job (a top-level function: it pickles by name)."""
    return task.run()


@dataclass
class GrowSchedule:
    """The state of one grow: which cells wait, run, are settled; the sources they get."""

    world: World
    centre: str
    rings: int
    step: float
    proxy: str = "sphere"
    camera_height: float | None = None
    settings: RestoreSettings = field(default_factory=RestoreSettings)
    sources: str = "parent"
    fuses: str = "rings"
    blocked: list[str] = field(default_factory=list)   # why a cell was skipped: a wall
    models: tuple[ModelFile, ...] = ()

    def __post_init__(self) -> None:
        world = self.world
        if world.grid_spacing is not None and abs(self.step - world.grid_spacing) > TOLERANCE:
            raise WorldError(f"this world's grid spacing is {world.grid_spacing:g}: a grow "
                             f"spawns onto cells, so at that step, not {self.step:g}")
        self.step = world.grid_spacing if world.grid_spacing is not None else self.step
        self.world = world.copy_structure()   # the world as it was planned: never placed in
        self.cells = plan_cells(self.world, self.centre, self.rings, self.step, self.sources,
                                self.fuses)
        self.views = {s.cell: fusion.source_view(s) for s in self.world.scenes.values()
                      if s.cell is not None and s.panorama is not None}
        self.off_grid = [fusion.source_view(s) for s in self.world.scenes.values()
                         if s.cell is None and s.panorama is not None]
        self._off_grid_places = [s.position for s in self.world.scenes.values()
                                 if s.cell is None]
        self.by_cell = {p.step.cell: p for p in self.cells}
        self.order = {p.step.cell: k for k, p in enumerate(self.cells)}
        self.state: dict[Cell, str] = {p.step.cell: "waiting" for p in self.cells}
        self.results: dict[Cell, SpawnResult] = {}
        self._next = 0   # the first cell of the plan not handed back by `placeable`
        self._waiting_on = {p.step.cell: len(p.waits_for) for p in self.cells}
        self._dependents: dict[Cell, list[Cell]] = {p.step.cell: [] for p in self.cells}
        for p in self.cells:
            for c in p.waits_for:
                self._dependents[c].append(p.step.cell)
        self._users = {c: len(d) for c, d in self._dependents.items()}  # not yet settled
        self._ripe = [self.order[c] for c, n in self._waiting_on.items() if n == 0]
        heapq.heapify(self._ripe)
        self._asked = WarpSettings.asked(self.proxy, self.camera_height)
        self.settled_count = 0

    @property
    def total(self) -> int:
        return len(self.cells)

    def settled(self, cell: Cell) -> bool:
        return self.state[cell] in ("done", "skipped", "failed")

    def ready(self) -> list[SpawnTask]:
        """The tasks of every waiting cell whose waits are over, in the plan's order (a cell
        that cannot be grown is settled as skipped on the way, which may free others)."""
        tasks: list[SpawnTask] = []
        while self._ripe:
            p = self.cells[heapq.heappop(self._ripe)]
            task = self._task(p)
            if task is None:
                self.state[p.step.cell] = "skipped"
                self._settle(p)
            else:
                self.state[p.step.cell] = "running"
                tasks.append(task)
        return tasks

    def _task(self, p: PlannedCell) -> SpawnTask | None:
        g = p.step
        source = self.views.get(g.parent_cell)
        if source is None:
            return None   # its parent was skipped or failed
        if any(math.dist(p.target, place) < max(0.1 * self.step, 0.01)
               for place in self._off_grid_places):
            return None   # someone stands there off-grid (`spawn.occupant`'s rule)
        depth = source.depth.get() if source.depth is not None else None
        if depth is not None:
            from ..geometry.clearance import obstacle_ahead
            obstacle = obstacle_ahead(depth, g.yaw, self.world.camera_height)  # its own floor
            if obstacle is not None and self.step > obstacle.free:
                self.blocked.append(f"{cell_label(g.cell)}: a surface {obstacle.distance:.2f} "
                                    f"ahead of its parent's place (at most {obstacle.free:.2f})")
                return None
        geometry = self._asked.for_parent(depth is not None)
        parent = self.world.scene_at(g.parent_cell)
        request = SpawnRequest(parent.id if parent is not None else "?", g.yaw, self.step,
                               geometry.proxy, geometry.camera_height, self.settings,
                               cell=g.cell, depth_sources=geometry.depth_sources)
        others: list[fusion.SourceView] = []
        if self.sources == "near":
            r = math.ceil(fusion.reach_for(self.step) / self.step)
            window = ((g.cell[0] + dc, g.cell[1] + dr)
                      for dc in range(-r, r + 1) for dr in range(-r, r + 1))
            known = [self.views[c] for c in window if c in self.views and c != g.parent_cell
                     and (c not in self.state or c in p.waits_for)]
            others = fusion.nearest(known + self.off_grid, p.target, fusion.reach_for(self.step),
                                    with_depth=geometry.depth_sources)
        return SpawnTask(g.cell, request, source.position, source.panorama.get(), depth,
                         tuple((v.id, v.position, v.panorama.get(),
                                v.depth.get() if v.depth is not None else None)
                               for v in others), self.models)

    def finished(self, cell: Cell, result: SpawnResult) -> None:
        p = self.by_cell[cell]
        if self._users[cell]:   # a source of cells still to come
            self.views[cell] = fusion.SourceView(  # named by its cell until it is placed
                cell_label(cell), p.target, ImageRef(result.panorama),
                ImageRef(result.depth) if result.depth is not None else None)
        self.results[cell] = result
        self.state[cell] = "done"
        self._settle(p)

    def failed(self, cell: Cell) -> None:
        self.state[cell] = "failed"
        self._settle(self.by_cell[cell])

    def placeable(self) -> list[Grown]:
        """The finished cells that can be placed now: in the plan's order, each once every
        cell planned before it is settled (so ids are handed out in the same order)."""
        out = []
        while self._next < len(self.cells) and self.settled(self.cells[self._next].step.cell):
            p = self.cells[self._next]
            result = self.results.pop(p.step.cell, None)
            if result is not None:
                out.append(Grown(p.step, result))
            self._next += 1
        return out

    def _settle(self, p: PlannedCell) -> None:
        """`p` is settled: the cells waiting on it may be ripe, and the pixels of the cells
        nobody waits for any more are forgotten (the world holds them)."""
        self.settled_count += 1
        for c in p.waits_for:
            self._users[c] -= 1
            if self._users[c] == 0:
                self.views.pop(c, None)
        for d in self._dependents[p.step.cell]:
            self._waiting_on[d] -= 1
            if self._waiting_on[d] == 0:
                heapq.heappush(self._ripe, self.order[d])

