"""Known scenes at positions: a panorama someone already has (a photo taken there, a
render) placed into a world where it stands (pure Python, no Qt).

A position falls on a grid cell when it lies within a tenth of a grid step of where that
cell's scene would stand (the grid's spacing and origin taken from the on-grid scenes); a
scene placed there gets the cell and links with its grid neighbours. Elsewhere it stays
off-grid and links with the nearest scene within two grid steps.
"""

from __future__ import annotations

import numpy as np

from ..world.model import (MAX_CELL, ImageRef, Scene, World, bearing, check_place, grid_step,
                           nearest_first, scenes_around)
from .spawn import occupant, place_taken
from .worlds import root_scene

SNAP = 0.1  # of a grid step: how near a position must be to a cell's place


def cell_at(world: World, position) -> tuple[int, int] | None:
    """The grid cell whose place `position` is, or None (off the grid's places, or beyond
    the grid's range)."""
    anchors = _on_grid(world)
    if not anchors:
        return (0, 0)
    step = grid_step(world)
    cell, place = min(anchors, key=lambda a: bearing(a[1], position)[1])
    north, east = position[0] - place[0], position[1] - place[1]
    dcol, drow = east / step, -north / step
    if abs(dcol - round(dcol)) > SNAP or abs(drow - round(drow)) > SNAP:
        return None
    found = (cell[0] + round(dcol), cell[1] + round(drow))
    return found if max(abs(found[0]), abs(found[1])) <= MAX_CELL else None


def _on_grid(world: World) -> list[tuple[tuple[int, int], tuple[float, float]]]:
    """(cell, position) of every on-grid scene."""
    return [(s.cell, s.position) for s in world.scenes.values() if s.cell is not None]


def cell_position(world: World, cell) -> tuple[float, float] | None:
    """Where the scene of `cell` would stand, from the on-grid scene nearest to it in the
    grid (north is row − 1, east col + 1); None in a world with no grid yet."""
    anchors = _on_grid(world)
    if not anchors:
        return None
    (col, row), place = min(anchors, key=lambda a: (abs(a[0][0] - cell[0])
                                                    + abs(a[0][1] - cell[1]), a[0]))
    step = grid_step(world)
    return (place[0] - (cell[1] - row) * step, place[1] + (cell[0] - col) * step)


def place_known(world: World, panorama: np.ndarray, position, title: str, source: str,
                depth: np.ndarray | None = None, encoded=None,
                depth_origin: str = "exact") -> tuple[Scene, list[tuple[str, str]]]:
    """The scene and its (a, b) links for a known panorama at `position`, not yet added.
    PlaceTaken (naming the scene) when a scene already stands there."""
    position = check_place(position, None)[0]
    step = grid_step(world)
    cell = cell_at(world, position)
    holder = world.scene_at(cell) if cell is not None else None
    if holder is not None and bearing(holder.position, position)[1] > SNAP * step:
        cell = None  # the cell's scene was moved there: this one stays off-grid
    there = occupant(world, position, cell, step)
    if there is not None:
        raise place_taken(there)
    scene = root_scene(world, panorama, title, source, cell=None, encoded=encoded)
    scene.position, scene.cell = position, cell
    if depth is not None:
        scene.depth, scene.depth_origin = ImageRef(depth), depth_origin
    return scene, _links(world, scene, step)


def _links(world: World, scene: Scene, step: float) -> list[tuple[str, str]]:
    if scene.cell is not None:
        near = [o.id for o in scenes_around(world, scene.cell)]
    else:
        found = nearest_first(world.scenes.values(), scene.position)
        near = [s.id for d, s in found[:1] if d <= 2 * step]
    return [p for sid in near for p in ((scene.id, sid), (sid, scene.id))]

