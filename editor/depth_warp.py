"""The depth warp: a panorama with per-pixel depth, moved by `step` towards `yaw`, through
its mesh (pure numpy/OpenCV, no Qt).

Each source pixel centre is a 3-D point (its ray times its depth; `inf` stays a direction).
Neighbouring pixels form triangles, wrapping across the seam. A quad whose corners jump in
depth (a silhouette, not a slanted surface) is cut, so what it would have spanned stays a
hole instead of being smeared over. The triangles are rasterized at the new viewpoint with
a z-buffer (the nearer surface wins); each covered output pixel gets the source position
it shows, and the image is sampled there with OpenCV's `remap`. Out come the warped image,
its depth (distance from the new viewpoint; NaN in holes), the hole mask (pixels no source
surface reaches) and the stretch map (source over output solid angle, as
`warp.stretch_map`; 1 in holes).

A silhouette is told from a slanted surface by comparing each log-depth step between
neighbours with the steps beside it: a floor seen at a grazing angle changes depth quickly
but smoothly, an object's edge jumps once (the idea of Matrix-3D's and HunyuanWorld's mesh
cuts, with a test that does not tear grazing floors). The caps round the poles, which the
pixel grid cannot triangulate in equirectangular coordinates, are filled from the nearest
covered row of their column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .equirect import column_yaws, row_pitches, sample_float
from .warp import WarpParameterError, check_step

JUMP = 0.04          # a log-depth step below this (4 %) is never a cut
JUMP_RATIO = 4.0     # …above it, one this many times the steps beside it is
MAX_AREA = 4096      # a triangle whose box holds more output pixels is a tear: cut
POLE_ROWS = 2        # uncovered rows this close to a pole are the cap, not a hole


@dataclass(frozen=True)
class DepthWarp:
    image: np.ndarray      # H×W(×C), the source's dtype
    depth: np.ndarray      # H×W float32: distance from the new viewpoint, inf sky, NaN holes
    holes: np.ndarray      # H×W bool: no source surface reaches these pixels
    stretch: np.ndarray    # H×W float32: 1 unchanged, < 1 magnified, 1 in holes


def check_depth(depth, shape, what: str = "depth") -> np.ndarray:
    """A depth map for a panorama of `shape`: H×W, float, positive, no NaN (inf = sky)."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.shape != tuple(shape[:2]):
        raise WarpParameterError(f"{what} is {'×'.join(map(str, depth.shape[::-1]))}, the "
                                 f"panorama {shape[1]}×{shape[0]}")
    if depth.dtype.kind != "f":
        raise WarpParameterError(f"{what} must be floating point, got {depth.dtype}")
    depth = depth.astype(np.float32, copy=False)
    if np.isnan(depth).any():
        raise WarpParameterError(f"{what} contains NaN")
    if (depth <= 0).any():
        raise WarpParameterError(f"{what} has values ≤ 0 (distances must be positive)")
    return depth


def cut_edges(logd: np.ndarray, axis: int, far: float = np.inf) -> np.ndarray:
    """Edges between neighbours along `axis` that are depth jumps (True = cut): a surface
    nearer than `far` next to infinity, or a log-depth step over JUMP and JUMP_RATIO times
    the steps beside it. (Beyond `far` the move shifts a point by under half a pixel, so a
    horizon of floor against sky does not tear.)"""
    finite = np.isfinite(logd)
    fa, fb = (finite[:-1], finite[1:]) if axis == 0 else (finite[:, :-1], finite[:, 1:])
    la, lb = (logd[:-1], logd[1:]) if axis == 0 else (logd[:, :-1], logd[:, 1:])
    near = np.where(fa, la, lb) < math.log(far)
    with np.errstate(invalid="ignore"):
        g = np.abs(np.diff(logd, axis=axis))
    g = np.where(fa & fb, g, 0.0)
    pad = [(0, 0), (0, 0)]
    pad[axis] = (2, 2)
    gp = np.pad(g, pad, mode="edge")
    n = g.shape[axis]
    a, b, c, e = (gp[k:k + n] if axis == 0 else gp[:, k:k + n] for k in (0, 1, 3, 4))
    # The median of four, the mean of the middle two: (sum - largest - smallest) / 2.
    median = 0.5 * (a + b + c + e - np.maximum(np.maximum(a, b), np.maximum(c, e))
                    - np.minimum(np.minimum(a, b), np.minimum(c, e)))
    return ((fa != fb) & near) | ((g > JUMP) & (g > JUMP_RATIO * median))


def depth_warp(image: np.ndarray, depth: np.ndarray, yaw_deg: float,
               step: float) -> DepthWarp:
    """Warp `image` (with `depth`, the ray distance of each pixel) to the viewpoint `step`
    away towards `yaw_deg` (degrees; the warp's conventions)."""
    step = check_step(step)
    if not math.isfinite(yaw_deg):
        raise WarpParameterError(f"yaw must be a finite number, got {yaw_deg}")
    h, w = image.shape[:2]
    depth = check_depth(depth, image.shape)
    mesh = _Mesh.build(depth, yaw_deg, step)
    buf = _ZBuffer(h, w)
    # In bands of quad rows: every numpy call stays short (the GIL is released often, so
    # the editor's event loop never waits long on a worker) and its arrays stay in cache.
    for r0 in range(0, h - 1, BAND_ROWS):
        r1 = min(r0 + BAND_ROWS, h - 1)
        boxes = _Boxes.of(mesh, r0, r1)
        # The others first: where the triangles round a pixel centre tie (a surface that
        # does not move), the last one drawn wins, and so it is the same one at the seam.
        _draw_triangles(mesh, r0 * w + np.flatnonzero(boxes.others), buf)
        _draw_small_quads(mesh, r0, boxes, buf)
    zbuf = buf.z.astype(np.float64).reshape(h, w)
    return _compose(image, zbuf, buf.src_x.reshape(h, w), buf.src_y.reshape(h, w),
                    buf.stretch.reshape(h, w))


BAND_ROWS = 32   # quad rows drawn at a time
EPS = 1e-6       # barycentric slack: a pixel centre on a shared edge is inside both sides
HALVES = ((0, 1, 2), (1, 3, 2))   # a quad's triangles a-b-c and b-d-c, by corner


def _keep_quads(depth: np.ndarray, step: float) -> np.ndarray:
    """Quads (y, x)–(y+1, x+1), the right column wrapping round: False where an edge jumps."""
    logd = np.log(depth)  # float32: the cut test needs no more
    far = max(step, 1e-9) * depth.shape[1] / math.pi  # parallax of half a pixel
    cut_v = cut_edges(logd, 0, far)                                        # (h-1) × w
    cut_h = cut_edges(np.concatenate([logd, logd[:, :1]], axis=1), 1, far)  # h × w
    return ~(cut_v | np.roll(cut_v, -1, axis=1) | cut_h[:-1] | cut_h[1:])


@dataclass(frozen=True)
class _Mesh:
    """Every source pixel centre at the new viewpoint: output coordinates u, v and z-buffer
    key z (float32, h × (w+1): the first column repeated at the right, so the right corners
    of quad column x are column x+1 even at the seam); which quads are kept, and the cosine
    of each quad row's pitch (at row y + ½)."""
    u: np.ndarray
    v: np.ndarray
    z: np.ndarray
    keep: np.ndarray      # (h-1) × w
    cos_row: np.ndarray   # h-1

    @staticmethod
    def build(depth: np.ndarray, yaw_deg: float, step: float) -> _Mesh:
        h = depth.shape[0]
        u, v, key = _project(depth, yaw_deg, step)
        u, v = u.astype(np.float32), v.astype(np.float32)
        u, v, key = (np.concatenate([a, a[:, :1]], axis=1) for a in (u, v, key))
        cos_row = np.cos(np.radians(row_pitches(h)[:-1]) - math.radians(90.0 / h))
        return _Mesh(u, v, key, _keep_quads(depth, step), cos_row.astype(np.float32))

    @property
    def width(self) -> int:
        return self.keep.shape[1]

    def corners(self, grid: np.ndarray, r0: int, r1: int) -> tuple[np.ndarray, ...]:
        """a = (y, x), b = (y, x+1), c = (y+1, x), d = (y+1, x+1) of quad rows r0..r1-1."""
        return grid[r0:r1, :-1], grid[r0:r1, 1:], grid[r0 + 1:r1 + 1, :-1], \
            grid[r0 + 1:r1 + 1, 1:]


class _ZBuffer:
    """The nearest surface so far at each output pixel: its key, the source position it
    shows and its stretch."""

    def __init__(self, h: int, w: int):
        self.z = np.full(h * w, np.inf, np.float32)
        self.src_x = np.zeros(h * w, np.float32)
        self.src_y = np.zeros(h * w, np.float32)
        self.stretch = np.ones(h * w, np.float32)

    def nearest(self, pix: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Take the nearer of each candidate (pixel `pix`, key `z`) and what is there; True
        where a candidate is now the nearest (its attributes are then to be written)."""
        np.minimum.at(self.z, pix, z)  # fast since numpy 1.25
        return z <= self.z[pix]

    def write(self, pix, src_x, src_y, stretch) -> None:
        self.src_x[pix], self.src_y[pix], self.stretch[pix] = src_x, src_y, stretch


def _weights(u, v, px, py):
    """Barycentric weights l0, l1 of the points (px, py) in triangles (u0, v0)–(u1, v1)–
    (u2, v2) (corner lists), how they change one pixel right (dx0, dx1) and one down (dy0,
    dy1), and twice the signed area; weights are inf or NaN in degenerate triangles."""
    u0, u1, u2 = u
    v0, v1, v2 = v
    a, b, c, d = v1 - v2, u2 - u1, v2 - v0, u0 - u2
    area2 = a * d - b * c
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1 / area2
        dx0, dy0, dx1, dy1 = a * inv, b * inv, c * inv, d * inv
        ex, ey = px - u2, py - v2
        l0 = dx0 * ex + dy0 * ey
        l1 = dx1 * ex + dy1 * ey
    return l0, l1, (dx0, dy0, dx1, dy1), area2


def _inside(l0, l1):
    with np.errstate(invalid="ignore"):
        return (l0 >= -EPS) & (l1 >= -EPS) & (l0 + l1 <= 1 + EPS)


def _stretch(v, area2, cos_row, h: int):
    """Solid angle at the old viewpoint over the one at the new, for each triangle: half a
    source pixel (a triangle is half a quad) against the triangle's output area, each
    weighted by the cosine of its pitch (equirectangular pixels shrink towards the poles)."""
    pitch_out = math.pi / 2 - ((v[0] + v[1] + v[2]) / 3 + 0.5) * (math.pi / h)
    return (0.5 * cos_row) / np.maximum(0.5 * np.abs(area2) * np.cos(pitch_out), 1e-12)


def _source_offset(half: int, l0, l1):
    """Where in its quad, from corner a, a point of weights l0, l1 lies: triangle a-b-c has
    b one column right and c one row down; b-d-c has b and d right, d and c down."""
    if half == 0:
        return l1, 1 - l0 - l1
    return l0 + l1, 1 - l0


@dataclass(frozen=True)
class _Boxes:
    """The output pixel boxes of the quads of rows r0..r1-1: columns bx..bx+nx, rows
    by..by+ny (empty if nx or ny < 0), and which quads are small (kept, a box of at most
    2×2 pixels, as nearly all are: a quad spans about one pixel) or others (kept, may
    cover a pixel, and bigger or across the seam)."""
    bx: np.ndarray
    by: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    small: np.ndarray
    others: np.ndarray

    @staticmethod
    def of(mesh: _Mesh, r0: int, r1: int) -> _Boxes:
        u, v = mesh.corners(mesh.u, r0, r1), mesh.corners(mesh.v, r0, r1)
        umin = np.minimum(np.minimum(u[0], u[1]), np.minimum(u[2], u[3]))
        umax = np.maximum(np.maximum(u[0], u[1]), np.maximum(u[2], u[3]))
        vmin = np.minimum(np.minimum(v[0], v[1]), np.minimum(v[2], v[3]))
        vmax = np.maximum(np.maximum(v[0], v[1]), np.maximum(v[2], v[3]))
        bx, by = np.ceil(umin), np.ceil(vmin)
        nx, ny = np.floor(umax) - bx, np.floor(vmax) - by
        seam = umax - umin > mesh.width / 2  # then the box is wrong: unwrap per triangle
        keep = mesh.keep[r0:r1]
        nonempty = (nx >= 0) & (ny >= 0)
        small = keep & ~seam & nonempty & (nx <= 1) & (ny <= 1)
        return _Boxes(bx, by, nx, ny, small, keep & ~small & (seam | nonempty))


def _draw_small_quads(mesh: _Mesh, r0: int, boxes: _Boxes, buf: _ZBuffer) -> None:
    """Z-buffer the small quads of the band from row r0: both triangles against the box's
    four pixels, on whole-band arrays (no per-quad gathers; each pixel's weights are the
    box corner's plus a step)."""
    w, h = mesh.width, mesh.keep.shape[0] + 1
    r1 = r0 + boxes.bx.shape[0]
    u, v, z = (mesh.corners(g, r0, r1) for g in (mesh.u, mesh.v, mesh.z))
    bx, by, nx, ny = boxes.bx, boxes.by, boxes.nx, boxes.ny
    in_box = {(ox, oy): boxes.small & (nx >= ox) & (ny >= oy) for oy in (0, 1) for ox in (0, 1)}
    cos_row = mesh.cos_row[r0:r1, None]
    for half, corners in enumerate(HALVES):
        tu, tv, tz = ([g[k] for k in corners] for g in (u, v, z))
        l0, l1, (dx0, dy0, dx1, dy1), area2 = _weights(tu, tv, bx, by)
        live = np.abs(area2) > 1e-9
        stretch = np.broadcast_to(_stretch(tv, area2, cos_row, h), area2.shape)
        for (ox, oy), box in in_box.items():
            w0, w1 = l0 + (ox * dx0 + oy * dy0), l1 + (ox * dx1 + oy * dy1)
            i = np.flatnonzero(box & live & _inside(w0, w1))
            w0, w1 = w0.ravel()[i], w1.ravel()[i]
            key = w0 * tz[0].ravel()[i] + w1 * tz[1].ravel()[i] + (1 - w0 - w1) * \
                tz[2].ravel()[i]
            # int32: the largest panorama (16384×8192) has 2^27 pixels.
            pix = (by.ravel()[i].astype(np.int32) + np.int32(oy)) * np.int32(w) + \
                (bx.ravel()[i].astype(np.int32) + np.int32(ox))
            win = buf.nearest(pix, key)
            i, w0, w1 = i[win], w0[win], w1[win]
            qy, qx = np.divmod(i.astype(np.int32), np.int32(w))
            dx, dy = _source_offset(half, w0, w1)
            buf.write(pix[win], qx + dx, (r0 + qy) + dy, stretch.ravel()[i])


def _draw_triangles(mesh: _Mesh, quads: np.ndarray, buf: _ZBuffer) -> None:
    """Z-buffer the triangles of the kept quads numbered `quads` (flat, y·w + x) that
    are not small: magnified ahead, flattened near the poles, or across the seam.
    A shape of box at a time; the limit is on the box's area, not its width, since
    triangles are wide by the poles."""
    if not len(quads):
        return
    w, h = mesh.width, mesh.keep.shape[0] + 1
    qy, qx = np.divmod(quads.astype(np.int32), np.int32(w))
    at = [(qy, qx), (qy, qx + 1), (qy + 1, qx), (qy + 1, qx + 1)]
    for half, corners in enumerate(HALVES):
        tu, tv, tz = ([g[at[k]] for k in corners] for g in (mesh.u, mesh.v, mesh.z))
        # Unwrap across the seam: every corner on the first one's side.
        tu[1:] = [t + np.float32(w) * np.round((tu[0] - t) / np.float32(w)) for t in tu[1:]]
        bx = np.ceil(np.minimum(np.minimum(tu[0], tu[1]), tu[2]))
        by = np.ceil(np.minimum(np.minimum(tv[0], tv[1]), tv[2]))
        nx = np.floor(np.maximum(np.maximum(tu[0], tu[1]), tu[2])) - bx + 1
        ny = np.floor(np.maximum(np.maximum(tv[0], tv[1]), tv[2])) - by + 1
        area2 = (tv[1] - tv[2]) * (tu[0] - tu[2]) - (tu[2] - tu[1]) * (tv[2] - tv[0])
        stretch = _stretch(tv, area2, mesh.cos_row[qy], h)
        ok = np.flatnonzero((nx > 0) & (ny > 0) & (np.abs(area2) > 1e-9))
        kx = 2 ** np.ceil(np.log2(nx[ok])).astype(np.int64)
        ky = 2 ** np.ceil(np.log2(ny[ok])).astype(np.int64)
        fits = (kx * ky <= MAX_AREA) & (nx[ok] <= w // 2)  # else a tear: cut
        ok, shape_id = ok[fits], kx[fits] * (MAX_AREA + 1) + ky[fits]
        for sid in np.unique(shape_id):
            t = ok[shape_id == sid]
            bw, bh = int(sid // (MAX_AREA + 1)), int(sid % (MAX_AREA + 1))
            gy, gx = np.divmod(np.arange(bw * bh, dtype=np.float32), bw)
            px = bx[t, None] + gx[None, :]
            py = by[t, None] + gy[None, :]
            m = (gx[None, :] < nx[t, None]) & (gy[None, :] < ny[t, None]) & (py >= 0) & \
                (py < h)
            t = np.broadcast_to(t[:, None], m.shape)[m]
            l0, l1, _, _ = _weights([c[t] for c in tu], [c[t] for c in tv], px[m], py[m])
            inside = _inside(l0, l1)
            t, l0, l1 = t[inside], l0[inside], l1[inside]
            pix = py[m][inside].astype(np.int32) * np.int32(w) + \
                np.mod(px[m][inside], w).astype(np.int32)
            key = l0 * tz[0][t] + l1 * tz[1][t] + (1 - l0 - l1) * tz[2][t]
            win = buf.nearest(pix, key)
            t, l0, l1 = t[win], l0[win], l1[win]
            dx, dy = _source_offset(half, l0, l1)
            buf.write(pix[win], qx[t] + dx, qy[t] + dy, stretch[t])


SKY = 1e30   # the z-buffer key of points at infinity: behind every surface


def _project(depth: np.ndarray, yaw_deg: float, step: float):
    """Output pixel coordinates (u, v) and z-buffer keys (distance from the new viewpoint,
    SKY for infinity) of every source pixel centre."""
    h, w = depth.shape
    # float64: in float32 a pixel centre can round across a triangle's edge, and then a
    # no-move warp would leave pinholes.
    yaw = np.radians(column_yaws(w))[None, :]
    pitch = np.radians(row_pitches(h))[:, None]
    far = ~np.isfinite(depth)
    d = np.where(far, 1.0, depth).astype(np.float64)
    a = math.radians(yaw_deg)
    cx, cy = np.where(far, 0.0, step * math.cos(a)), np.where(far, 0.0, step * math.sin(a))
    cp = np.cos(pitch)
    qx = d * cp * np.cos(yaw) - cx
    qy = d * cp * np.sin(yaw) - cy
    qz = d * np.sin(pitch)
    horizontal = np.hypot(qx, qy)
    u = (np.arctan2(qy, qx) + math.pi) * (w / (2 * math.pi)) - 0.5
    v = (math.pi / 2 - np.arctan2(qz, horizontal)) * (h / math.pi) - 0.5
    key = np.where(far, SKY, np.hypot(horizontal, qz)).astype(np.float32)
    return u, v, key


def _compose(image, zbuf, src_x, src_y, stretch) -> DepthWarp:
    h, w = zbuf.shape
    covered = np.isfinite(zbuf)
    # The caps round the poles: take the nearest covered row of the column.
    for rows in (range(POLE_ROWS - 1, -1, -1), range(h - POLE_ROWS, h)):
        for y in rows:
            nxt = y + 1 if y < POLE_ROWS else y - 1
            gap = ~covered[y] & covered[nxt]
            for a in (zbuf, src_x, src_y, stretch):
                a[y, gap] = a[nxt, gap]
            covered[y] |= gap
    # A cut quad leaves a strip narrower than a pixel along every silhouette even when
    # nothing was disoccluded: such one-pixel lines are filled from the farther neighbour
    # (what shows through a disocclusion lies behind); a real hole holds a 2×2 block.
    thin = ~covered & (cv2.morphologyEx((~covered).astype(np.uint8), cv2.MORPH_OPEN,
                                        np.ones((2, 2), np.uint8)) == 0)
    if thin.any():
        best = np.full(int(thin.sum()), -1.0)
        pick = [np.zeros_like(best) for _ in range(3)]
        ys, xs = np.nonzero(thin)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                ny, nx = np.clip(ys + dy, 0, h - 1), (xs + dx) % w
                ok = covered[ny, nx] & (zbuf[ny, nx] > best)
                best[ok] = zbuf[ny, nx][ok]
                for dst, src in zip(pick, (src_x, src_y, stretch)):
                    dst[ok] = src[ny, nx][ok]
        filled = best >= 0
        fy, fx = ys[filled], xs[filled]
        zbuf[fy, fx] = best[filled]
        for dst, src in zip((src_x, src_y, stretch), pick):
            dst[fy, fx] = src[filled]
        covered[fy, fx] = True
    out = sample_float(image, src_x, src_y)
    if out.ndim == 3 and image.ndim == 2:
        out = out[:, :, 0]
    holes = ~covered
    out[holes] = 0
    depth = np.where(zbuf >= SKY / 2, np.inf, zbuf).astype(np.float32)
    depth[holes] = np.nan
    stretch[holes] = 1.0
    return DepthWarp(out, depth, holes, stretch)
