"""One surface per place: which of a world's scene meshes draws each place (pure numpy).

Every scene with depth sees part of the world, and neighbours see much of it twice: drawn
from each, the overlaps are discs that disagree by a little (carried depth drifts) and a
ray from between the scenes hits whichever is nearer, often the wrong one. Here each
triangle is kept only by the scene that sees its place best — the smallest footprint of
a pixel there, distance over the cosine of the angle between its ray and the surface —
among the scenes that see it (the place's distance from the scene agrees with the scene's
own depth in that direction), with a margin so that the boundaries between owners
overlap a little instead of leaving slits.

Triangles stretched along their rays (a sheet across a depth jump the depth test let
through, or a surface seen at a grazing angle) are cut: their longest edge spans many
pixel footprints. The far field — beyond a backdrop radius round the viewpoints, where
every scene sees the floor edge-on and the meshes fan out into radial spikes — is drawn
once, by the scene nearest the world's centre, pulled in along its rays onto a vertical
cylinder (the backdrop): a painted wall, as stage sets have, that looks right from every
viewpoint inside it and stays above the floor.

Points are world positions in glTF axes (+X east, +Y up, +Z south; the floor at Y = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .equirect import angles, pixel_coords
from .mesh import Grid, surface_quads

SEEN_TOLERANCE = 0.05   # relative: a place within 5 % of a scene's depth there is seen
OWNER_MARGIN = 1.15     # a place is kept unless another scene sees it this much better
STRETCH = 14.0          # a triangle's longest edge over its nearest corner's pixel footprint
BACKDROP_MARGIN = 2.5   # radii beyond the farthest viewpoint to the backdrop
FIN_TOLERANCE = 0.05    # relative: a patch this far in front of what a scene sees is a fin
CANDIDATES = 8          # the nearest viewpoints that may see a scene's places better


@dataclass(frozen=True)
class Viewer:
    """A scene as a witness: its viewpoint (world, glTF axes), its depth on a grid, and
    which of the grid's quads its own mesh draws (uncut and unstretched): a place it sees
    only where its mesh has a hole is not its to take."""

    at: np.ndarray         # (3,)
    depth: np.ndarray      # rows × 2·rows ray distances, inf = sky
    drawn: np.ndarray      # (rows − 1) × 2·rows bools, quad (y, x)–(y+1, x+1), wrapping

    @classmethod
    def of(cls, at: np.ndarray, grid: Grid) -> "Viewer":
        return cls(at, grid.depth, drawn_quads(grid))

    def looked_up(self, points: np.ndarray):
        """For world points (N×3): their distance from this viewpoint, the nearest and
        farthest depth of the quad of this scene's grid in their direction, and whether
        its mesh draws that quad."""
        rel = points - self.at
        # glTF (east, up, south) back to our frame (north, east, up) for the angles.
        yaw, pitch = angles(np.stack([-rel[:, 2], rel[:, 0], rel[:, 1]], -1))
        h, w = self.depth.shape
        u, v = pixel_coords(yaw, pitch, w, h)
        x = np.floor(u).astype(np.int64) % w
        y = np.clip(np.floor(v).astype(np.int64), 0, h - 2)
        corners = np.stack([self.depth[y, x], self.depth[y, (x + 1) % w],
                            self.depth[y + 1, x], self.depth[y + 1, (x + 1) % w]])
        return (np.linalg.norm(rel, axis=1), corners.min(axis=0), corners.max(axis=0),
                self.drawn[y, x])

    @staticmethod
    def draws(r, nearest, farthest, drawn) -> np.ndarray:
        """From `looked_up`: whether this scene's mesh draws each point's place."""
        return (drawn & (r >= nearest * (1 - SEEN_TOLERANCE))
                & (r <= farthest * (1 + SEEN_TOLERANCE)))


@dataclass(frozen=True)
class Backdrop:
    """The vertical cylinder (radius round a centre, glTF X/Z) the far field is drawn on,
    and which scene draws it."""

    centre: np.ndarray   # (2,): X, Z
    radius: float
    owner: int           # index of the scene nearest the centre

    @classmethod
    def round(cls, viewpoints: np.ndarray, margin: float = BACKDROP_MARGIN) -> "Backdrop":
        xz = viewpoints[:, [0, 2]]
        centre = (xz.min(axis=0) + xz.max(axis=0)) / 2
        spread = np.linalg.norm(xz - centre, axis=1)
        return cls(centre, float(spread.max() + margin), int(np.argmin(spread)))

    def beyond(self, points: np.ndarray) -> np.ndarray:
        return np.linalg.norm(points[..., [0, 2]] - self.centre, axis=-1) > self.radius

    def pulled_in(self, points: np.ndarray, viewpoint: np.ndarray) -> np.ndarray:
        """Points beyond the backdrop moved back along their rays from `viewpoint` (inside
        it) onto it; the others unchanged."""
        far = self.beyond(points)
        d = points[far] - viewpoint
        o = viewpoint[[0, 2]] - self.centre
        dx = d[:, [0, 2]]
        # |o + t·dx| = radius, the root with t in (0, 1): the ray leaves the cylinder.
        a = np.einsum("ij,ij->i", dx, dx)
        b = dx @ o
        c = o @ o - self.radius ** 2
        t = (-b + np.sqrt(np.maximum(b * b - a * c, 0.0))) / a
        out = points.copy()
        out[far] = viewpoint + d * t[:, None]
        return out


def footprints(corners: np.ndarray, viewpoint: np.ndarray, grid_angle: float):
    """For triangles (M×3×3 world points) seen from `viewpoint`: their centroid, unit
    normal, the pixel footprint at the centroid (distance / |cos| of the incidence) and
    how stretched each is (longest edge over the nearest corner's footprint across a
    grid cell of `grid_angle` radians)."""
    centroid = corners.mean(axis=1)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    ray = centroid - viewpoint
    r = np.linalg.norm(ray, axis=1)
    cos = np.abs(np.einsum("ij,ij->i", normal, ray)) / np.maximum(r, 1e-12)
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
    nearest = np.linalg.norm(corners - viewpoint, axis=2).min(axis=1)
    stretch = edges / np.maximum(nearest * grid_angle, 1e-12)
    return centroid, normal, r / np.maximum(cos, 1e-3), stretch


def kept_faces(corners: np.ndarray, own: int, viewers: list[Viewer], backdrop: Backdrop,
               grid_angle: float, filled: np.ndarray | None = None) -> np.ndarray:
    """Which triangles (M×3×3 world points) of scene `own` are its to draw: not stretched,
    not the far field unless it draws the backdrop, and not seen clearly better by one of
    the nearest other scenes."""
    here = viewers[own].at
    centroid, normal, footprint, stretch = footprints(corners, here, grid_angle)
    if own == backdrop.owner:
        # Its far field whatever the stretch (it is pulled in), and every triangle that
        # reaches past the backdrop, so it meets the others' surfaces without a gap.
        far = backdrop.beyond(corners).any(axis=1)
        keep = (stretch <= STRETCH) | far
    else:
        far = backdrop.beyond(centroid)
        keep = (stretch <= STRETCH) & ~far
    near = np.argsort([np.linalg.norm(v.at - here) for v in viewers])
    for other in near[1:CANDIDATES + 1]:
        test = keep & ~far
        if not test.any():
            break
        witness = viewers[int(other)]
        places = centroid[test]
        looked = witness.looked_up(places)
        r, nearest = looked[0], looked[1]
        seen = witness.draws(*looked)
        # A silhouette's closing patch stands in space another scene sees through: a fin.
        through = np.zeros(len(r), bool) if filled is None else (
            filled[test] & np.isfinite(nearest) & (nearest > r * (1 + FIN_TOLERANCE)))
        cos = np.abs(np.einsum("ij,ij->i", normal[test], places - witness.at))
        theirs = r / np.maximum(cos / np.maximum(r, 1e-12), 1e-3)
        better = (seen & (theirs * OWNER_MARGIN < footprint[test])) | through
        idx = np.flatnonzero(test)
        keep[idx[better]] = False
    return keep


def drawn_quads(grid: Grid) -> np.ndarray:
    """The quads of a scene's grid that its mesh draws: kept by the depth test, with no
    side or diagonal longer than STRETCH footprints."""
    points = grid.points().astype(np.float64)
    keep, _ = surface_quads(grid.depth)
    a, b = points[:-1], np.roll(points, -1, axis=1)[:-1]
    c, d = points[1:], np.roll(points, -1, axis=1)[1:]
    edges = np.max([np.linalg.norm(p - q, axis=-1) for p, q in
                    ((a, b), (a, c), (b, d), (c, d), (b, c))], axis=0)
    nearest = np.min([np.linalg.norm(p, axis=-1) for p in (a, b, c, d)], axis=0)
    return keep & (edges / np.maximum(nearest * grid_angle(len(grid.ys)), 1e-12) <= STRETCH)


def grid_angle(rows: int) -> float:
    """The angle between neighbouring nodes of a rows × 2·rows grid."""
    return math.pi / rows
