"""How far a viewpoint can move before it walks into something (pure numpy).

A move is a horizontal segment from the viewpoint at the camera's height. Every pixel of the
scene's depth is a surface point; those between just above the floor and just above the
eye, within the camera's body radius of the move's line and ahead of it, are in the way;
the nearest along the line is the free distance. The floor and what hangs higher than the
eye never block. The floor's height is the depth's own — the median height of what is seen
straight down (below 70°) — so a world whose camera height disagrees with its depth does
not turn its floor into a wall; the camera height serves only where nothing is below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .equirect import column_yaws, row_pitches

BODY = 0.03            # the camera's radius, in sphere radii: the margin kept from surfaces
FLOOR_TOLERANCE = 0.02  # surfaces this close to the floor's height are the floor
STRAIGHT_DOWN = -70.0  # degrees: what is seen below this is the floor the camera stands on
SAMPLE_WIDTH = 1024    # the depth is read at this width at most (a pixel ≈ 0.35°)


def floor_height(depth: np.ndarray, default: float | None = None) -> float | None:
    """The height of the floor below the viewpoint (negative), as the depth sees it: the
    median height of what lies straight down (below STRAIGHT_DOWN); `default` when too
    little of it is seen."""
    h, w = depth.shape
    rows = np.flatnonzero(row_pitches(h) < STRAIGHT_DOWN)
    if len(rows) == 0:
        return default
    band = np.asarray(depth[rows[0]:], np.float32)
    heights = band * np.sin(np.radians(row_pitches(h)[rows[0]:]))[:, None].astype(np.float32)
    seen = np.isfinite(heights)
    if seen.sum() < 16:
        return default
    return float(np.median(heights[seen]))


def onto_the_floor(depth: np.ndarray, floor: float | None = None) -> np.ndarray:
    """`depth` with every surface point that lies below the floor plane pulled back onto
    it along its ray (a warp or a hole's completion can push points under the ground;
    nothing real is there). `floor`: its height (negative), else the depth's own."""
    floor = floor_height(depth) if floor is None else floor
    if floor is None or floor >= 0:
        return depth
    h = depth.shape[0]
    down = -np.sin(np.radians(row_pitches(h)))[:, None].astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        to_floor = np.where(down > 1e-6, -floor / down, np.inf).astype(np.float32)
        under = np.isfinite(depth) & (depth > to_floor * (1 + FLOOR_TOLERANCE))
    return np.where(under, to_floor, depth).astype(np.float32) if under.any() else depth


@dataclass(frozen=True)
class Obstacle:
    """The nearest surface in the way of a move: how far along it, and where it is seen."""

    distance: float     # along the move, to the surface
    yaw: float          # where the panorama shows it, degrees
    pitch: float

    @property
    def free(self) -> float:
        """How far the camera may move: up to its body's radius from the surface."""
        return max(0.0, self.distance - BODY)


@dataclass(frozen=True)
class _Nearest:
    """Per column of the (sampled) depth, the nearest surface in the way of a move at the
    camera's height, as the horizontal distance to it (inf: none) and its row."""

    yaws: np.ndarray       # (W,) degrees
    pitches: np.ndarray    # (H,) degrees
    reach: np.ndarray      # (W,) horizontal distance to the nearest surface in the band
    rows: np.ndarray       # (W,) its row


def _nearest_per_column(depth: np.ndarray, camera_height: float, body: float) -> _Nearest:
    """What blocks a move lies between just above the floor and just above the eye; in a
    column (one azimuth) the surface nearest horizontally is the first any move meets
    there: a move at an angle Δ from the column meets it `reach·cos Δ` along, if
    `reach·|sin Δ|` is within the body's radius (the farther ones only later, if at all)."""
    stride = max(1, math.ceil(depth.shape[1] / SAMPLE_WIDTH))
    d = np.asarray(depth, np.float32)[::stride, ::stride]
    h, w = d.shape
    pitches = row_pitches(h)
    rad = np.radians(pitches)[:, None]
    seen_floor = floor_height(d)
    floor = -camera_height if seen_floor is None else seen_floor
    with np.errstate(invalid="ignore"):   # the sky is inf: inf × 0 is no surface
        z = d * np.sin(rad).astype(np.float32)
        across = d * np.cos(rad).astype(np.float32)
        in_band = np.isfinite(d) & (z > floor + FLOOR_TOLERANCE) & (z < body) & (across > 1e-3)
    across = np.where(in_band, across, np.inf)
    rows = np.argmin(across, axis=0)
    return _Nearest(column_yaws(w), pitches, across[rows, np.arange(w)], rows)


def _along(nearest: _Nearest, yaw_deg: np.ndarray, body: float) -> np.ndarray:
    """(len(yaw_deg), columns that see a surface): how far along a move towards each yaw
    each column's nearest surface is met (inf: the move passes it)."""
    seen = np.isfinite(nearest.reach)
    reach, column = nearest.reach[seen], np.radians(nearest.yaws[seen])
    move = np.radians(np.asarray(yaw_deg, np.float64))
    # cos and sin of (column − move) from those of each (outer products, no trig per pair)
    cc, sc, cm, sm = np.cos(column), np.sin(column), np.cos(move), np.sin(move)
    along = reach * (np.outer(cm, cc) + np.outer(sm, sc))
    lateral = reach * np.abs(np.outer(cm, sc) - np.outer(sm, cc))
    return np.where((along > 1e-3) & (lateral < body), along, np.inf)


def obstacle_ahead(depth: np.ndarray, yaw_deg: float, camera_height: float,
                   body: float = BODY) -> Obstacle | None:
    """The nearest surface in the way of a move towards `yaw_deg` (None: nothing within
    the depth's reach)."""
    nearest = _nearest_per_column(depth, camera_height, body)
    along = _along(nearest, np.array([yaw_deg]), body)[0]
    if not np.isfinite(along).any():
        return None
    c = int(np.argmin(along))
    column = np.flatnonzero(np.isfinite(nearest.reach))[c]
    return Obstacle(float(along[c]), float(nearest.yaws[column]),
                    float(nearest.pitches[nearest.rows[column]]))


@dataclass(frozen=True)
class Clearance:
    """The distance to the nearest surface in the way of a move towards every whole degree
    of yaw (inf: nothing within the depth's reach), computed at once for a dial."""

    distances: np.ndarray   # (360,): index k is yaw k°

    @property
    def frees(self) -> np.ndarray:
        """(360,): how far the camera may move towards each whole degree (Obstacle.free)."""
        return np.maximum(self.distances - BODY, 0.0)

    def distance(self, yaw_deg: float) -> float:
        """Towards `yaw_deg`: the nearer of its two whole degrees (a spawn checks the exact
        yaw; between two degrees the nearer surface is the safer word)."""
        k = math.floor(yaw_deg % 360.0)
        return float(min(self.distances[k % 360], self.distances[(k + 1) % 360]))

    def free(self, yaw_deg: float) -> float:
        """How far the camera may move towards `yaw_deg` (Obstacle.free; inf: no limit)."""
        return max(0.0, self.distance(yaw_deg) - BODY)


def clearance(depth: np.ndarray, camera_height: float, body: float = BODY) -> Clearance:
    """The free distance towards every whole degree: obstacle_ahead's answer for 360 yaws
    for about the cost of one."""
    along = _along(_nearest_per_column(depth, camera_height, body), np.arange(360.0), body)
    return Clearance(along.min(axis=1, initial=np.inf))
