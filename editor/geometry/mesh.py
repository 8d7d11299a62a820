"""A scene's surface as a textured mesh (its nodes are the PLY's points), for 3-D export (pure
numpy/OpenCV, no Qt).

The depth map is subsampled on a grid of rows × 2·rows of its pixels (evenly spread, as
fine as a budget of triangles or points allows), so every node is a point the scene really
shows: its pixel's ray times its depth, never a blend of a silhouette and what lies behind
it, and its texture coordinate is that pixel's. Neighbours form triangles, wrapping across
the seam, cut where the depth jumps by the depth warp's own test (`depth_warp.kept_quads`)
(the cut closed at the nearer surface's distance) and left out towards the sky (infinite
depth). The price of point sampling: details
thinner than the grid's spacing may fall between nodes.

Axes are glTF's: +X east (our y), +Y up (our z), +Z south (−our x); one unit is one sphere
radius and the floor is at Y = 0, so a scene's viewpoint is at (y, camera height, −x). Our
world frame (x north, y east, z up) is left-handed and glTF's right-handed: the mapping
keeps east east and up up, so nothing is mirrored. The caps within half a grid row of the
zenith and the nadir stay open: under the viewpoint a hole of radius about
camera height × tan(90°/rows), 2 mm for a 0.3 m eye height at 250 rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .depth_warp import check_depth, cut_edges, kept_quads, wrapped_cut_edges
from .equirect import column_yaws, directions, row_pitches
from .reprojection import proxy_hits
from ..warp import Proxy

MIN_ROWS = 8   # the coarsest grid: 8 × 16 nodes
MIN_TRIANGLES = 4 * MIN_ROWS * (MIN_ROWS - 1)
MIN_POINTS = 2 * MIN_ROWS * MIN_ROWS


@dataclass(frozen=True)
class SceneMesh:
    vertices: np.ndarray   # N×3 float32, glTF axes, relative to the scene's viewpoint
    faces: np.ndarray      # M×3 int32, counter-clockwise seen from the viewpoint
    uv: np.ndarray         # N×2 float32, (0, 0) the panorama's top-left corner; at the
    #                        seam u runs past 1 by half a node (textures repeat, glTF's default)
    filled: np.ndarray     # M bools: the face closes a silhouette (surface_quads' fill)

    def subset(self, faces: np.ndarray, vertices: np.ndarray | None = None) -> "SceneMesh":
        """The mesh of the faces where `faces` (M bools) is true, without the vertices
        they leave unused; with `vertices`, moved there first (N×3, same order)."""
        return _compact(self.vertices if vertices is None else vertices,
                        self.faces[faces], self.uv, self.filled[faces])


def rows_for_triangles(height: int, max_triangles: int) -> int:
    """Rows of the finest grid whose (rows − 1) × 2·rows quads make at most `max_triangles`
    triangles, and no finer than the depth map (at least MIN_ROWS)."""
    rows = (1 + math.isqrt(1 + max(max_triangles, 0))) // 2  # 4·r·(r − 1) ≤ max_triangles
    return max(MIN_ROWS, min(rows, height))


def rows_for_points(height: int, max_points: int) -> int:
    """Rows of the finest grid of at most `max_points` nodes (rows × 2·rows)."""
    return max(MIN_ROWS, min(math.isqrt(max(max_points, 0) // 2), height))


@dataclass(frozen=True)
class Grid:
    """Pixels of a depth map on a rows × 2·rows grid (rows and columns each increasing)."""

    ys: np.ndarray      # rows: the pixel row of each grid row
    xs: np.ndarray      # 2·rows: the pixel column of each grid column
    depth: np.ndarray   # rows × 2·rows: their depths
    shape: tuple[int, int]  # the depth map's (H, W)

    @classmethod
    def sample(cls, depth: np.ndarray, rows: int) -> "Grid":
        h, w = depth.shape
        ys = np.minimum((np.arange(rows) + 0.5) * h // rows, h - 1).astype(np.int64)
        xs = np.minimum((np.arange(2 * rows) + 0.5) * w // (2 * rows), w - 1).astype(np.int64)
        return cls(ys, xs, depth[ys[:, None], xs[None, :]], (h, w))

    def rays(self) -> np.ndarray:
        """Each node's pixel's ray (unit vectors, glTF axes)."""
        h, w = self.shape
        rays = directions(column_yaws(w)[self.xs][None, :], row_pitches(h)[self.ys][:, None])
        return gltf_axes(rays)

    def points(self) -> np.ndarray:
        """Each node's 3-D point (glTF axes, from the viewpoint); zero in the sky."""
        return (self.rays() * self.finite_depth()[..., None]).astype(np.float32)

    def finite_depth(self) -> np.ndarray:
        return np.where(np.isfinite(self.depth), self.depth, 0.0)


def gltf_axes(xyz: np.ndarray) -> np.ndarray:
    """World-frame vectors (…, 3: north, east, up) in glTF axes (east, up, south)."""
    return np.stack([xyz[..., 1], xyz[..., 2], -xyz[..., 0]], axis=-1)


def viewpoint(position: tuple[float, float], camera_height: float) -> np.ndarray:
    """Where a scene's viewpoint stands, in glTF axes (the floor at Y = 0)."""
    return np.array([position[1], camera_height, -position[0]])


def surface_quads(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The quads (y, x)–(y+1, x+1) of a rows × cols grid of depths (the right column
    wrapping round) that make the surface: (kept, filled), each (rows−1) × cols.

    kept_quads cuts every quad between a surface and the sky, so an uncut quad with a
    finite corner is all surface (kept). A quad cut between two surfaces is filled: closed
    at the nearer one's distance (its far corners pulled forward along their rays), so from
    the viewpoint nothing shows through a silhouette, and the fill never reaches behind
    another surface or below the floor, as pushing near corners back would; seen from
    elsewhere it is a fin one grid cell wide."""
    finite = np.isfinite(depth)
    cut = ~kept_quads(np.log(depth))
    keep = ~cut & finite[:-1]
    right = np.roll(finite, -1, axis=1)
    fill = cut & finite[:-1] & finite[1:] & right[:-1] & right[1:]
    return keep, fill


# A cut quad with one corner across the jump keeps the triangle of the other three, so a
# silhouette runs along the depth edge (diagonally through quads), not in a staircase of
# whole quads. Its code names the triangle: its corners of the quad's a b / c d.
HALVES = {1: (0, 2, 1), 2: (1, 2, 3), 3: (0, 2, 3), 4: (0, 3, 1)}   # a c b, b c d, a c d, a d b


def kept_halves(depth: np.ndarray) -> np.ndarray:
    """For the quads of a rows × cols depth grid (the right column wrapping round) that
    the depth test cuts: which triangle (HALVES' code, 0 none) has its two sides uncut and
    three finite corners — a surface piece the quad's far corner is not part of."""
    logd = np.log(depth)
    finite = np.isfinite(depth)
    cut_v = cut_edges(logd, 0)                                              # left sides
    cut_h = wrapped_cut_edges(logd)                                         # top sides
    top, bottom, left, right = cut_h[:-1], cut_h[1:], cut_v, np.roll(cut_v, -1, axis=1)
    fr = np.roll(finite, -1, axis=1)
    a, b, c, d = finite[:-1], fr[:-1], finite[1:], fr[1:]
    halves = np.zeros(top.shape, np.uint8)
    for code, (ok_sides, cut_sides, corners) in {
            1: ((top, left), (right, bottom), (a, b, c)),
            2: ((right, bottom), (top, left), (b, c, d)),
            3: ((left, bottom), (top, right), (a, c, d)),
            4: ((top, right), (left, bottom), (a, b, d))}.items():
        fits = ~ok_sides[0] & ~ok_sides[1] & (cut_sides[0] | cut_sides[1])
        fits &= corners[0] & corners[1] & corners[2] & (halves == 0)
        halves[fits] = code
    return halves


def scene_mesh(depth: np.ndarray, max_triangles: int) -> SceneMesh:
    """The surface a depth map (H×2H ray distances, inf = sky) describes, in at most
    `max_triangles` triangles."""
    depth = check_depth(depth, depth.shape)
    grid = Grid.sample(depth, rows_for_triangles(depth.shape[0], max_triangles))
    (h, w), cols = depth.shape, len(grid.xs)
    keep, fill = surface_quads(grid.depth)

    # The vertex grid has one more column, a copy of the first with u past 1, so the
    # quads across the seam need no texture coordinate that jumps back to 0.
    def wrapped(a):
        return np.concatenate([a, a[:, :1]], axis=1).reshape(-1, *a.shape[2:])
    rays, distance = wrapped(grid.rays()), wrapped(grid.finite_depth())
    u = (np.append(grid.xs, grid.xs[0] + w) + 0.5) / w
    v = (grid.ys + 0.5) / h
    uv = np.stack(np.broadcast_arrays(u[None, :], v[:, None]), axis=-1).reshape(-1, 2)

    def corners(quads):
        i, j = np.nonzero(quads)
        a = (i * (cols + 1) + j).astype(np.int32)  # top left; b top right, c, d below
        return np.stack([a, a + 1, a + cols + 1, a + cols + 2], axis=1)

    halves = kept_halves(grid.depth)
    half_faces = [corners(halves == code)[:, list(order)] for code, order in HALVES.items()]
    filled = corners(fill)
    nearest = distance[filled].min(axis=1)
    points = np.concatenate([rays * distance[:, None],
                             (rays[filled] * nearest[:, None, None]).reshape(-1, 3)])
    uv = np.concatenate([uv, uv[filled].reshape(-1, 2)])
    quads = np.concatenate([corners(keep),
                            len(rays) + np.arange(4 * len(filled), dtype=np.int32).reshape(-1, 4)])
    # Seen from the viewpoint the panorama is not mirrored (yaw grows to the right, as
    # turning right from north faces east), so a, c, b runs counter-clockwise.
    a, b, c, d = quads.T
    filled_quads = np.arange(len(quads)) >= len(quads) - len(filled)
    halves_faces = np.concatenate(half_faces)
    return _compact(points, np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1),
                                            halves_faces]),
                    uv, np.concatenate([filled_quads, filled_quads,
                                        np.zeros(len(halves_faces), bool)]))


def _compact(points: np.ndarray, faces: np.ndarray, uv: np.ndarray,
             filled: np.ndarray) -> SceneMesh:
    """The mesh of `faces` with only the vertices they use, renumbered."""
    used = np.unique(faces)
    index = np.full(len(points), -1, np.int32)
    index[used] = np.arange(len(used), dtype=np.int32)
    return SceneMesh(points[used].astype(np.float32), index[faces].reshape(-1, 3),
                     uv[used].astype(np.float32), filled)


def proxy_depth(rows: int, camera_height: float) -> np.ndarray:
    """The depth map (rows × 2·rows) of the floor proxy seen from its centre: the unit
    sphere cut by the floor `camera_height` below (what a scene without depth is warped
    through)."""
    rays = directions(column_yaws(2 * rows)[None, :], row_pitches(rows)[:, None])
    px, py, pz = proxy_hits(rays[..., 0], rays[..., 1], rays[..., 2], 0.0, 0.0,
                            Proxy.make("floor", camera_height))
    return np.sqrt(px * px + py * py + pz * pz).astype(np.float32)
