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


def kept_quads(logd: np.ndarray, far: float = np.inf) -> np.ndarray:
    """The quads (y, x)–(y+1, x+1) of an H×W log-depth grid, the right column wrapping
    round to the first, none of whose four edges `cut_edges` cuts: (H−1)×W, True = kept."""
    cut_v = cut_edges(logd, 0, far)                                        # (h-1) × w
    cut_h = cut_edges(np.concatenate([logd, logd[:, :1]], axis=1), 1, far)  # h × w
    return ~(cut_v | np.roll(cut_v, -1, axis=1) | cut_h[:-1] | cut_h[1:])


def depth_warp(image: np.ndarray, depth: np.ndarray, yaw_deg: float,
               step: float) -> DepthWarp:
    """Warp `image` (with `depth`, the ray distance of each pixel) to the viewpoint `step`
    away towards `yaw_deg` (degrees; the warp's conventions)."""
    step = check_step(step)
    if not math.isfinite(yaw_deg):
        raise WarpParameterError(f"yaw must be a finite number, got {yaw_deg}")
    h, w = image.shape[:2]
    depth = check_depth(depth, image.shape)
    u, v, key = _project(depth, yaw_deg, step)

    logd = np.log(depth)  # float32: the cut test needs no more
    far = max(step, 1e-9) * w / math.pi  # parallax of half a pixel
    keep = kept_quads(logd, far)

    # Corner grids of every quad, as contiguous slices: a = (y, x), b = (y, x+1),
    # c = (y+1, x), d = (y+1, x+1); x+1 wraps, and its source column is x+1 (the padded one).
    def corners(a):
        right = np.roll(a, -1, axis=1)
        return {"a": a[:-1][keep], "b": right[:-1][keep], "c": a[1:][keep], "d": right[1:][keep]}
    cu, cv, ck = corners(u.astype(np.float32)), corners(v.astype(np.float32)), corners(key)
    ys, xs = np.divmod(np.flatnonzero(keep).astype(np.int32), np.int32(w))
    ys, xs = ys.astype(np.float32), xs.astype(np.float32)
    sx = {"a": xs, "b": xs + 1, "c": xs, "d": xs + 1}
    sy = {"a": ys, "b": ys, "c": ys + 1, "d": ys + 1}
    cos_quad = np.cos(np.radians(row_pitches(h)) - math.radians(90.0 / h)).astype(
        np.float32)[ys.astype(np.int64)]  # at row y + ½

    n = len(ys)
    buf = _ZBuffer(h * w)
    halves = (("a", "b", "c"), ("b", "d", "c"))
    # In bands of quad rows: every numpy call stays short (the GIL is released often, so
    # the editor's event loop never waits long on a worker) and its arrays stay in cache.
    bounds = np.searchsorted(ys, np.arange(0, h + BAND_ROWS, BAND_ROWS, dtype=np.float32))
    for q0, q1 in zip(bounds[:-1], bounds[1:]):
        if q0 == q1:
            continue
        for k, names in enumerate(halves):
            tri_u = [cu[n_][q0:q1] for n_ in names]
            # Unwrap across the seam: every corner on the first one's side.
            tri_u[1:] = [t + np.float32(w) * np.round((tri_u[0] - t) / np.float32(w))
                         for t in tri_u[1:]]
            _rasterize(tri_u, [cv[n_][q0:q1] for n_ in names],
                       [ck[n_][q0:q1] for n_ in names], w, h, buf, k * n + int(q0))
    # Interpolate source positions and stretch once per covered pixel.
    src_x = np.zeros(h * w, np.float32)
    src_y = np.zeros(h * w, np.float32)
    stretch = np.ones(h * w, np.float32)
    pixels = np.flatnonzero(buf.tri >= 0)
    for chunk in np.array_split(pixels, max(1, len(pixels) // (BAND_ROWS * w))):
        _interpolate(chunk, buf, n, halves, cu, cv, sx, sy, cos_quad, w, h, src_x, src_y,
                     stretch)
    zbuf = np.where(buf.tri >= 0, buf.z, np.inf).astype(np.float64)
    return _compose(image, zbuf.reshape(h, w), src_x.reshape(h, w), src_y.reshape(h, w),
                    stretch.reshape(h, w))


BAND_ROWS = 32


def _interpolate(pixels, buf, n, halves, cu, cv, sx, sy, cos_quad, w, h, src_x, src_y,
                 stretch) -> None:
    """Source position and stretch of the covered output `pixels`, from their triangles."""
    half, q = np.divmod(buf.tri[pixels], n)
    l0, l1 = buf.l0[pixels], buf.l1[pixels]
    l2 = 1 - l0 - l1
    first = half == 0
    # Corner offsets within the quad: triangle a-b-c has b one column right and c one row
    # down; b-d-c has b and d right, d and c down. So the source position is the quad's
    # corner plus the weights of the shifted corners.
    for names, sel, dx, dy in ((halves[0], first, l1, l2), (halves[1], ~first, l0 + l1,
                                                             l1 + l2)):
        qq, at = q[sel], pixels[sel]
        src_x[at] = sx["a"][qq] + dx[sel]
        src_y[at] = sy["a"][qq] + dy[sel]
        # Solid angle of the patch at the old viewpoint over the one at the new: half a
        # source pixel (each triangle is half a quad) against the triangle's output area,
        # each weighted by the cosine of its pitch (equirectangular pixels shrink towards
        # the poles).
        tu = [cu[n_][qq] for n_ in names]
        tu[1:] = [t + np.float32(w) * np.round((tu[0] - t) / np.float32(w)) for t in tu[1:]]
        tv = [cv[n_][qq] for n_ in names]
        area = 0.5 * np.abs((tv[1] - tv[2]) * (tu[0] - tu[2]) + (tu[2] - tu[1]) * (tv[0] - tv[2]))
        pitch_out = math.pi / 2 - ((tv[0] + tv[1] + tv[2]) / 3 + 0.5) * (math.pi / h)
        stretch[at] = (0.5 * cos_quad[qq]) / np.maximum(area * np.cos(pitch_out), 1e-12)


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


SMALL = 2   # boxes up to SMALL×SMALL pixels go in SMALL² passes over all their triangles


class _ZBuffer:
    """The nearest triangle so far at each output pixel: its key, its id and two of its
    barycentric weights (the source position is interpolated once, at the end)."""

    def __init__(self, n: int):
        self.z = np.full(n, np.inf, np.float32)
        self.tri = np.full(n, -1, np.int32)  # 2 triangles a pixel: below 2^31
        self.l0 = np.zeros(n, np.float32)
        self.l1 = np.zeros(n, np.float32)


def _rasterize(U, V, Z, w: int, h: int, buf: _ZBuffer, base: int):
    """Z-buffer triangles (corner lists U, V: output pixel coordinates, Z: keys) into
    `buf`; triangle i is recorded as base + i."""
    u0, u1, u2 = U
    v0, v1, v2 = V
    bx0 = np.ceil(np.minimum(np.minimum(u0, u1), u2))
    by0 = np.ceil(np.minimum(np.minimum(v0, v1), v2))
    nx = np.floor(np.maximum(np.maximum(u0, u1), u2)) - bx0 + 1
    ny = np.floor(np.maximum(np.maximum(v0, v1), v2)) - by0 + 1
    denom = (v1 - v2) * (u0 - u2) + (u2 - u1) * (v0 - v2)
    live = (nx > 0) & (ny > 0) & (np.abs(denom) > 1e-9)
    small = live & (nx <= SMALL) & (ny <= SMALL)
    tri = np.flatnonzero(small)
    for oy in range(SMALL):
        for ox in range(SMALL):
            py = by0[tri] + oy
            t = tri[(nx[tri] > ox) & (ny[tri] > oy) & (py >= 0) & (py < h)]
            _candidates(t, bx0[t] + ox, by0[t] + oy, U, V, Z, denom, w, buf, base)
    # The rest (magnified ahead, flattened near the poles): a shape of box at a time; the
    # limit is on the box's area, not its width, since triangles are wide by the poles.
    big = np.flatnonzero(live & ~small)
    kx = 2 ** np.ceil(np.log2(nx[big])).astype(np.int64)
    ky = 2 ** np.ceil(np.log2(ny[big])).astype(np.int64)
    fits = (kx * ky <= MAX_AREA) & (nx[big] <= w // 2)
    big, kx, ky = big[fits], kx[fits], ky[fits]
    shape_id = kx * (MAX_AREA + 1) + ky
    for sid in np.unique(shape_id):
        idx = big[shape_id == sid]
        bw, bh = int(sid // (MAX_AREA + 1)), int(sid % (MAX_AREA + 1))
        gy, gx = np.divmod(np.arange(bw * bh, dtype=np.float32), bw)
        px = bx0[idx, None] + gx[None, :]
        py = by0[idx, None] + gy[None, :]
        m = (gx[None, :] < nx[idx, None]) & (gy[None, :] < ny[idx, None]) & (py >= 0) & (py < h)
        t = np.broadcast_to(idx[:, None], m.shape)[m]
        _candidates(t, px[m], py[m], U, V, Z, denom, w, buf, base)


def _candidates(t, px, py, U, V, Z, denom, w, buf: _ZBuffer, base: int):
    """Output pixels (px, py) that may lie in triangles t: test, interpolate, z-buffer."""
    u0, u1, u2 = (c[t] for c in U)
    v0, v1, v2 = (c[t] for c in V)
    d = denom[t]
    l0 = ((v1 - v2) * (px - u2) + (u2 - u1) * (py - v2)) / d
    l1 = ((v2 - v0) * (px - u2) + (u0 - u2) * (py - v2)) / d
    inside = (l0 >= -1e-6) & (l1 >= -1e-6) & (l0 + l1 <= 1 + 1e-6)
    t, l0, l1 = t[inside], l0[inside], l1[inside]
    # int32: the largest panorama (16384×8192) has 2^27 pixels.
    pix = py[inside].astype(np.int32) * np.int32(w) + np.mod(px[inside], w).astype(np.int32)
    z = l0 * Z[0][t] + l1 * Z[1][t] + (1 - l0 - l1) * Z[2][t]
    np.minimum.at(buf.z, pix, z)
    win = z <= buf.z[pix]
    pix = pix[win]
    buf.tri[pix], buf.l0[pix], buf.l1[pix] = t[win].astype(np.int32) + np.int32(base), \
        l0[win], l1[win]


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
