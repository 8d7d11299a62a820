"""The depth warp: a panorama with per-pixel depth, moved by `step` towards `yaw`, through
its mesh (pure numpy/OpenCV, no Qt).

Each source pixel centre is a 3-D point (its ray times its depth; `inf` stays a direction).
Neighbouring pixels form quads of two triangles, wrapping across the seam. A quad whose
corners jump in depth (a silhouette, not a slanted surface) is cut, so what it would have
spanned stays a hole instead of being smeared over. The triangles are rasterized at the new
viewpoint with a z-buffer (the nearer surface wins); each covered output pixel gets the
source position it shows, and the image is sampled there with OpenCV's `remap`. Out come
the warped image, its depth (distance from the new viewpoint; NaN in holes), the hole mask
(pixels no source surface reaches) and the stretch map (source over output solid angle, as
`warp.stretch_map`; 1 in holes and in the sky, which does not move).

A silhouette is told from a slanted surface by comparing each log-depth step between
neighbours with the steps beside it: a floor seen at a grazing angle changes depth quickly
but smoothly, an object's edge jumps once (the idea of Matrix-3D's and HunyuanWorld's mesh
cuts, with a test that does not tear grazing floors). The caps round the poles, which the
pixel grid cannot triangulate in equirectangular coordinates, are filled from the nearest
covered row of their column.

The rasterizer is whole-array numpy, so it works by quads, not triangles or pixels: a quad
spans about one output pixel, and nearly every quad's box of output pixels is at most 2×2.
Each box pixel is tested against both triangles at once for all the quads that have it,
its barycentric weights the box corner's plus a step per column and row (no gathers per
pixel). Quads at infinity do not move, so they cover exactly their own corners: those
pixels are filled directly. Quads with bigger boxes (magnified ahead, flattened near the
poles) go the same way after the bands, ordered by box size so that those with a given box
pixel are a slice; the few huge ones, and those across the seam, per triangle. The z-test
is one np.minimum.at on int64 keys, a depth's float32 bits above a serial number, so equal
depths resolve in drawing order; what a pixel shows is written once a band, for the
candidates still nearest. Everything goes in bands of rows or chunks of quads, so that no
numpy call holds the GIL for long (the editor's event loop never waits on a worker) and the
temporaries stay in cache.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .equirect import column_yaws, row_pitches, sample_float
from ..warp import WarpParameterError, check_step

JUMP = 0.04          # a log-depth step below this (4 %) is never a cut
JUMP_RATIO = 4.0     # …above it, one this many times the steps beside it is
MAX_AREA = 4096      # a triangle whose box holds more output pixels is a tear: cut
SKY_FROM = 1e12      # distances from here on are sky (also a mix of SKY and a surface's)
IMAGE_TYPES = (np.uint8, np.uint16, np.int16, np.float32, np.float64)  # what remap takes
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
    if (depth >= SKY_FROM).any():  # as good as infinity, and kept apart from surfaces
        depth = np.where(depth >= SKY_FROM, np.float32(np.inf), depth)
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
    with np.errstate(invalid="ignore"):
        g = np.abs(np.diff(logd, axis=axis))
    g = np.where(fa & fb, g, 0.0)
    # Both tests only where they can pass (few edges), so the median is not taken for all.
    cut = fa != fb
    at = np.nonzero(cut)
    cut[at] = np.where(fa[at], la[at], lb[at]) < math.log(far)
    at = np.nonzero(g > JUMP)
    n = g.shape[axis]
    # The steps beside, two either way (the edge's own at the ends, as padding would).
    a, b, c, e = (g[tuple(np.clip(i + k, 0, n - 1) if dim == axis else i
                          for dim, i in enumerate(at))] for k in (-2, -1, 1, 2))
    # The median of four, the mean of the middle two: (sum - largest - smallest) / 2.
    median = 0.5 * (a + b + c + e - np.maximum(np.maximum(a, b), np.maximum(c, e))
                    - np.minimum(np.minimum(a, b), np.minimum(c, e)))
    cut[at] |= g[at] > JUMP_RATIO * median
    return cut


def depth_warp(image: np.ndarray, depth: np.ndarray, yaw_deg: float,
               step: float) -> DepthWarp:
    """Warp `image` (with `depth`, the ray distance of each pixel) to the viewpoint `step`
    away towards `yaw_deg` (degrees; the warp's conventions)."""
    step = check_step(step)
    if not math.isfinite(yaw_deg):
        raise WarpParameterError(f"yaw must be a finite number, got {yaw_deg}")
    h, w = image.shape[:2]
    if h < 4 or w < 8:
        raise WarpParameterError(f"a panorama of {w}×{h} is too small to warp (at least 8×4)")
    if image.dtype.type not in IMAGE_TYPES:
        raise WarpParameterError(f"images of type {image.dtype} cannot be warped")
    depth = check_depth(depth, image.shape)
    if step == 0.0:  # no move: the panorama as it is, seen whole
        return DepthWarp(image.copy(), depth.copy(), np.zeros((h, w), bool),
                         np.ones((h, w), np.float32))
    mesh = _Mesh.build(depth, yaw_deg, step)
    buf = _ZBuffer(h, w)
    sky = mesh.sky_quads()
    buf.fill_sky(mesh.vertices_of(sky))
    drawn = mesh.keep & ~sky
    # In bands of quad rows: every numpy call stays short (the GIL is released often, so
    # the editor's event loop never waits long on a worker) and its arrays stay in cache.
    others = []
    for r0 in range(0, h - 1, BAND_ROWS):
        q0, q1 = r0 * mesh.stride, min(r0 + BAND_ROWS, h - 1) * mesh.stride
        quads = _Quads.band(mesh, q0, q1)
        may_cover = drawn[q0:q1] & quads.may_cover()
        small = may_cover & quads.fits(2, 2)
        _draw_quads(quads.subset(quads.by_box(np.flatnonzero(small))), buf)
        buf.settle()
        others.append(q0 + np.flatnonzero(may_cover & ~small))
    # The bigger quads all together (a band has too few of each box size to be drawn well
    # alone): after the bands, but behind the small quads where depths tie (a surface that
    # does not move), as if drawn before them.
    _draw_others(mesh, np.concatenate(others), buf)
    buf.settle()
    return _compose(image, buf.depth().reshape(h, w), buf.src_x.reshape(h, w),
                    buf.src_y.reshape(h, w), buf.stretch.reshape(h, w))


BAND_ROWS = 32     # quad rows drawn at a time
CHUNK = 2 ** 18    # quads (or pixels of triangle boxes) drawn at a time outside the bands
EPS = 1e-6         # barycentric slack: a pixel centre on a shared edge is inside both sides
HALVES = ((0, 1, 2), (1, 3, 2))   # a quad's triangles a-b-c and b-d-c, by corner
BIG = (16, 4)      # a quad with a box over this many columns × rows is drawn per triangle


def wrapped_cut_edges(logd: np.ndarray, far: float = np.inf) -> np.ndarray:
    """`cut_edges` along the rows of a panorama's grid, round the seam: edge x joins
    column x and x + 1 (the last the first), each judged against the steps beside it on
    both sides, across the seam too (padded with the columns it wraps to)."""
    padded = np.concatenate([logd[:, -2:], logd, logd[:, :3]], axis=1)
    return cut_edges(padded, 1, far)[:, 2:2 + logd.shape[1]]


def kept_quads(logd: np.ndarray, far: float = np.inf) -> np.ndarray:
    """The quads (y, x)–(y+1, x+1) of an H×W log-depth grid, the right column wrapping
    round to the first, none of whose four edges `cut_edges` cuts: (H−1)×W, True = kept."""
    cut_v = cut_edges(logd, 0, far)                                        # (h-1) × w
    cut_h = wrapped_cut_edges(logd, far)                                   # h × w
    return ~(cut_v | np.roll(cut_v, -1, axis=1) | cut_h[:-1] | cut_h[1:])


def _keep_quads(depth: np.ndarray, step: float) -> np.ndarray:
    """The warp's quads: cut where an edge jumps, unless it lies so far that the move
    shifts it by under half a pixel (a horizon of floor against sky does not tear)."""
    far = max(step, 1e-9) * depth.shape[1] / math.pi
    return kept_quads(np.log(depth), far)  # float32: the cut test needs no more


@dataclass(frozen=True)
class _Mesh:
    """Every source pixel centre at the new viewpoint: output coordinates u, v and z-buffer
    key z (float32), row-major and flat with the first column repeated at the right, so the
    right corners of quad column x are column x+1 even at the seam, and one more element,
    so the last row's corners d stay in range. A quad is numbered by its corner a; `keep`
    (False in the repeated column) tells the uncut ones. cos_row is the cosine of each quad
    row's pitch (at row y + ½)."""
    u: np.ndarray
    v: np.ndarray
    z: np.ndarray
    keep: np.ndarray
    cos_row: np.ndarray
    h: int
    w: int

    @staticmethod
    def build(depth: np.ndarray, yaw_deg: float, step: float) -> _Mesh:
        h, w = depth.shape
        u, v, key = _project(depth, yaw_deg, step)
        u, v = u.astype(np.float32), v.astype(np.float32)
        u, v, z = (np.append(np.concatenate([a, a[:, :1]], axis=1), a[-1, :1])
                   for a in (u, v, key))
        keep = np.zeros((h - 1, w + 1), bool)
        keep[:, :w] = _keep_quads(depth, step)
        cos_row = np.cos(np.radians(row_pitches(h)[:-1]) - math.radians(90.0 / h))
        return _Mesh(u, v, z, keep.ravel(), cos_row.astype(np.float32), h, w)

    @property
    def stride(self) -> int:
        return self.w + 1

    def corner_offsets(self) -> tuple[int, int, int, int]:
        """Where corners a = (y, x), b = (y, x+1), c = (y+1, x), d = (y+1, x+1) are from a."""
        return 0, 1, self.stride, self.stride + 1

    def sky_quads(self) -> np.ndarray:
        """Kept quads whose four corners are at infinity: they do not move, so each covers
        exactly its four corners' pixels, with the sky key."""
        n = len(self.keep)
        sky = self.keep.copy()
        for k in self.corner_offsets():
            sky &= self.z[k:k + n] == SKY
        return sky

    def vertices_of(self, quads: np.ndarray) -> np.ndarray:
        """The pixels (h × w) that are a corner of one of `quads` (a mask)."""
        s, n = self.stride, len(quads)
        corner = np.zeros(self.h * s + 1, bool)
        for k in self.corner_offsets():
            corner[k:k + n] |= quads
        grid = corner[:self.h * s].reshape(self.h, s)
        grid[:, 0] |= grid[:, self.w]  # the repeated column is column 0
        return grid[:, :self.w]


@dataclass(frozen=True)
class _Quads:
    """Some quads of the mesh: their numbers, their corners a, b, c, d (u, v, z: four arrays
    each) and their box of output pixels: columns bx..bx+nx, rows by..by+ny (empty if nx or
    ny < 0). Across the seam (`seam`) the box is wrong: those quads are unwrapped per
    triangle."""
    mesh: _Mesh
    number: np.ndarray
    u: tuple[np.ndarray, ...]
    v: tuple[np.ndarray, ...]
    z: tuple[np.ndarray, ...]
    bx: np.ndarray
    by: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    seam: np.ndarray

    @staticmethod
    def band(mesh: _Mesh, q0: int, q1: int) -> _Quads:
        """Quads q0..q1-1, as slices of the mesh."""
        u, v, z = ([g[q0 + k:q1 + k] for k in mesh.corner_offsets()]
                   for g in (mesh.u, mesh.v, mesh.z))
        return _Quads.of(mesh, np.arange(q0, q1, dtype=np.int32), u, v, z)

    @staticmethod
    def numbered(mesh: _Mesh, number: np.ndarray) -> _Quads:
        """The quads numbered `number`, gathered from the mesh."""
        u, v, z = ([g[number + k] for k in mesh.corner_offsets()]
                   for g in (mesh.u, mesh.v, mesh.z))
        return _Quads.of(mesh, number, u, v, z)

    @staticmethod
    def of(mesh: _Mesh, number, u, v, z) -> _Quads:
        umin = np.minimum(np.minimum(u[0], u[1]), np.minimum(u[2], u[3]))
        umax = np.maximum(np.maximum(u[0], u[1]), np.maximum(u[2], u[3]))
        vmin = np.minimum(np.minimum(v[0], v[1]), np.minimum(v[2], v[3]))
        vmax = np.maximum(np.maximum(v[0], v[1]), np.maximum(v[2], v[3]))
        bx, by = np.ceil(umin), np.ceil(vmin)
        nx, ny = np.floor(umax) - bx, np.floor(vmax) - by
        return _Quads(mesh, number, tuple(u), tuple(v), tuple(z), bx, by, nx, ny,
                      umax - umin > mesh.w / 2)

    def fits(self, kx: int, ky: int) -> np.ndarray:
        """Quads whose box is at most kx × ky pixels, and not across the seam."""
        return (self.nx < kx) & (self.ny < ky) & ~self.seam

    def may_cover(self) -> np.ndarray:
        """Quads whose box is not empty (or is not known: across the seam)."""
        return ((self.nx >= 0) & (self.ny >= 0)) | self.seam

    def by_box(self, i: np.ndarray) -> np.ndarray:
        """The quads `i` in order of box rows, then columns, most first (so that those
        with a given box pixel are a range)."""
        rank = (self.ny[i] * (BIG[0] + 1) - self.nx[i]).astype(np.int16)
        return i[np.argsort(rank, kind="stable")]  # small integers: a radix sort

    def subset(self, i: np.ndarray) -> _Quads:
        """The quads `i` of these."""
        def corners(c):
            return tuple(a[i] for a in c)
        return _Quads(self.mesh, self.number[i], corners(self.u), corners(self.v),
                      corners(self.z), self.bx[i], self.by[i], self.nx[i], self.ny[i],
                      self.seam[i])


class _ZBuffer:
    """The nearest surface so far at each output pixel, as one int64 key: its depth's float32
    bits (which order as the depths do) above a serial number that counts down as
    candidates are drawn, so one np.minimum.at is the whole z-test and of equal depths the
    one drawn last wins (candidates drawn `behind` count down in a range of their own, above
    the others'; the sky's is 0, below all: where a surface ties with it, it is the sky
    too). What a pixel shows (source position, stretch) is written at settle(), for the
    candidates still nearest then."""

    EMPTY = np.iinfo(np.int64).max
    SKY_SERIAL, FRONT, BEHIND = 0, 2 ** 31 - 1, 2 ** 32 - 1  # where serials start

    def __init__(self, h: int, w: int):
        self.h, self.w = h, w
        self.key = np.full(h * w, self.EMPTY, np.int64)
        self.src_x = np.zeros(h * w, np.float32)
        self.src_y = np.zeros(h * w, np.float32)
        self.stretch = np.ones(h * w, np.float32)
        self.serial = {False: self.FRONT, True: self.BEHIND}
        self.pending: list[tuple[np.ndarray, ...]] = []

    @staticmethod
    def pack(z: np.ndarray, serial) -> np.ndarray:
        bits = np.asarray(z, np.float32).view(np.int32)
        bits = bits ^ ((bits >> 31) & np.int32(0x7FFFFFFF))  # negative depths order too
        return (bits.astype(np.int64) << 32) | serial

    def fill_sky(self, pixels: np.ndarray) -> None:
        """The sky at `pixels` (an h × w mask): it stays where it was, not stretched."""
        self.key[pixels.ravel()] = self.pack(np.array(SKY, np.float32), self.SKY_SERIAL)
        np.copyto(self.src_x.reshape(self.h, self.w), np.arange(self.w, dtype=np.float32),
                  where=pixels)
        np.copyto(self.src_y.reshape(self.h, self.w),
                  np.arange(self.h, dtype=np.float32)[:, None], where=pixels)

    def offer(self, pix, z, src_x, src_y, stretch, behind: bool = False) -> None:
        """Z-test candidates (output pixel, depth) now; what the winners show (source
        position, stretch) is written at settle()."""
        n, start = len(pix), self.serial[behind]
        if n > start - (self.FRONT if behind else self.SKY_SERIAL):  # run out: from now
            start = self.BEHIND if behind else self.FRONT            # on ties go to the older
        key = self.pack(z, start - np.arange(n, dtype=np.int64))
        self.serial[behind] = start - n
        np.minimum.at(self.key, pix, key)  # fast since numpy 1.25
        self.pending.append((pix, key, src_x, src_y, stretch))

    def settle(self) -> None:
        for pix, key, *shown in self.pending:
            win = self.key[pix] == key
            at = pix[win]
            for dst, src in zip((self.src_x, self.src_y, self.stretch), shown):
                dst[at] = src[win]
        self.pending.clear()

    def depth(self) -> np.ndarray:
        """The keys as distances (inf where nothing was drawn)."""
        bits = (self.key >> 32).astype(np.int32)
        bits ^= (bits >> 31) & np.int32(0x7FFFFFFF)
        return np.where(self.key == self.EMPTY, np.float32(np.inf), bits.view(np.float32))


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
    return (l0 >= -EPS) & (l1 >= -EPS) & (l0 + l1 <= 1 + EPS)


def _interpolate(l0, l1, z):
    return l0 * z[0] + l1 * z[1] + (1 - l0 - l1) * z[2]


def _stretch(v, area2, cos_row, h: int):
    """Solid angle at the old viewpoint over the one at the new, for each triangle: half a
    source pixel (a triangle is half a quad) against the triangle's output area, each
    weighted by the cosine of its pitch (equirectangular pixels shrink towards the poles)."""
    pitch_out = math.pi / 2 - ((v[0] + v[1] + v[2]) / 3 + 0.5) * (math.pi / h)
    return (0.5 * cos_row) / np.maximum(0.5 * np.abs(area2) * np.cos(pitch_out), 1e-12)


def _draw_quads(quads: _Quads, buf: _ZBuffer, behind: bool = False) -> None:
    """Z-buffer `quads`, in order by_box(): both triangles against every pixel of the box, a
    pixel of the box at a time over all quads that have it. No per-pixel gathers: a pixel's
    weights are the box corner's plus a step per column and row."""
    if not len(quads.number):
        return
    mesh = quads.mesh
    row, column = np.divmod(quads.number, mesh.stride)  # of corner a, in the source
    qy, qx = row.astype(np.float32), column.astype(np.float32)
    # int32: the largest panorama (16384×8192) has 2^27 pixels.
    box_pix = quads.by.astype(np.int32) * np.int32(mesh.w) + quads.bx.astype(np.int32)
    # Quads with box rows 0..ny are quads[starts[ny]:starts[ny + 1]].
    starts = np.searchsorted(quads.ny, np.arange(-0.5, quads.ny[-1] + 1))
    hits = []
    for half, corners in enumerate(HALVES):
        tu, tv, tz = ([g[k] for k in corners] for g in (quads.u, quads.v, quads.z))
        l0, l1, (dx0, dy0, dx1, dy1), area2 = _weights(tu, tv, quads.bx, quads.by)
        l0[np.abs(area2) <= 1e-9] = np.nan  # degenerate: inside nowhere
        stretch = _stretch(tv, area2, mesh.cos_row[row], mesh.h)
        for rows, (g0, g1) in enumerate(zip(starts[:-1], starts[1:]), 1):
            if g0 == g1:
                continue
            # Quads with box columns 0..ox or more: g0..ends[ox].
            ends = g0 + np.searchsorted(-quads.nx[g0:g1], -np.arange(quads.nx[g0] + 1),
                                        side="right")
            group = slice(g0, g1)
            for oy in range(rows):
                with np.errstate(invalid="ignore"):
                    row0, row1 = (l0[group] + oy * dy0[group], l1[group] + oy * dy1[group]) \
                        if oy else (l0[group], l1[group])
                for ox, end in enumerate(ends):
                    at = slice(g0, end)
                    w0, w1 = row0[:end - g0], row1[:end - g0]
                    with np.errstate(invalid="ignore"):  # NaN: degenerate
                        if ox:
                            w0, w1 = w0 + ox * dx0[at], w1 + ox * dx1[at]
                        i = np.flatnonzero(_inside(w0, w1))
                    w0, w1, i = w0[i], w1[i], i + g0
                    dx, dy = _source_offset(half, w0, w1)
                    hits.append((box_pix[i] + np.int32(oy * mesh.w + ox),
                                 _interpolate(w0, w1, [c[i] for c in tz]), qx[i] + dx,
                                 qy[i] + dy, stretch[i]))
    pix, z, src_x, src_y, shown_stretch = (np.concatenate(a) for a in zip(*hits))
    buf.offer(pix, z, src_x, src_y, shown_stretch, behind)


def _source_offset(half: int, l0, l1):
    """Where in its quad, from corner a, a point of weights l0, l1 lies: triangle a-b-c has
    b one column right and c one row down; b-d-c has b and d right, d and c down."""
    if half == 0:
        return l1, 1 - l0 - l1
    return l0 + l1, 1 - l0


def _draw_others(mesh: _Mesh, number: np.ndarray, buf: _ZBuffer) -> None:
    """Z-buffer the quads numbered `number`, not small: magnified ahead, flattened near the
    poles, or across the seam. Those with a box up to BIG as quads, CHUNK at a time; the
    rest per triangle."""
    quads = _Quads.numbered(mesh, number)
    fits = np.flatnonzero(quads.fits(*BIG))
    for start in range(0, len(fits), CHUNK):
        some = quads.by_box(fits[start:start + CHUNK])
        _draw_quads(quads.subset(some), buf, behind=True)
    _draw_triangles(mesh, number[~quads.fits(*BIG)], buf)


def _draw_triangles(mesh: _Mesh, number: np.ndarray, buf: _ZBuffer) -> None:
    """Z-buffer the triangles of the quads numbered `number`, each over its own box, pixel
    by pixel, about CHUNK pixels at a time. A triangle whose box, rounded up to powers of
    two, holds more than MAX_AREA pixels is a tear: cut (the limit is on the area, not the
    width, since triangles are wide by the poles)."""
    s, w, h = mesh.stride, mesh.w, mesh.h
    cos = mesh.cos_row[number // s]
    qy, qx = (c.astype(np.float32) for c in np.divmod(number, s))
    for half, corners in enumerate(HALVES):
        tu, tv, tz = ([g[number + mesh.corner_offsets()[k]] for k in corners]
                      for g in (mesh.u, mesh.v, mesh.z))
        # Unwrap across the seam: every corner on the first one's side.
        tu[1:] = [t + np.float32(w) * np.round((tu[0] - t) / np.float32(w)) for t in tu[1:]]
        bx = np.ceil(np.minimum(np.minimum(tu[0], tu[1]), tu[2]))
        by = np.ceil(np.minimum(np.minimum(tv[0], tv[1]), tv[2]))
        nx = (np.floor(np.maximum(np.maximum(tu[0], tu[1]), tu[2])) - bx + 1).astype(np.int64)
        ny = (np.floor(np.maximum(np.maximum(tv[0], tv[1]), tv[2])) - by + 1).astype(np.int64)
        area2 = (tv[1] - tv[2]) * (tu[0] - tu[2]) - (tu[2] - tu[1]) * (tv[2] - tv[0])
        t = np.flatnonzero((nx > 0) & (ny > 0) & (np.abs(area2) > 1e-9))
        t = t[(_pow2(nx[t]) * _pow2(ny[t]) <= MAX_AREA) & (nx[t] <= w // 2)]
        stretch = _stretch(tv, area2, cos, h)
        count = nx[t] * ny[t]
        ends = np.cumsum(count)
        cuts = np.searchsorted(ends, np.arange(CHUNK, ends[-1] if len(t) else 0, CHUNK))
        for some in np.split(t, cuts):
            # Every (triangle, pixel of its box), row by row.
            count = nx[some] * ny[some]
            tri = np.repeat(some, count)
            k = np.arange(len(tri)) - np.repeat(np.cumsum(count) - count, count)
            oy, ox = np.divmod(k, nx[tri])
            px, py = bx[tri] + ox.astype(np.float32), by[tri] + oy.astype(np.float32)
            l0, l1, _, _ = _weights([c[tri] for c in tu], [c[tri] for c in tv], px, py)
            inside = np.flatnonzero(_inside(l0, l1) & (py >= 0) & (py < h))
            tri, l0, l1 = tri[inside], l0[inside], l1[inside]
            pix = py[inside].astype(np.int32) * np.int32(w) + \
                np.mod(px[inside], w).astype(np.int32)
            dx, dy = _source_offset(half, l0, l1)
            buf.offer(pix, _interpolate(l0, l1, [c[tri] for c in tz]), qx[tri] + dx,
                      qy[tri] + dy, stretch[tri], behind=True)


def _pow2(n: np.ndarray) -> np.ndarray:
    """The powers of two at or above n (n ≥ 1)."""
    return 2 ** np.ceil(np.log2(n)).astype(np.int64)


SKY = 1e30   # the z-buffer key of points at infinity: behind every surface


def _project(depth: np.ndarray, yaw_deg: float, step: float):
    """Output pixel coordinates (u, v) and z-buffer keys (distance from the new viewpoint,
    SKY for infinity) of every source pixel centre."""
    h, w = depth.shape
    # float64: in float32 a pixel centre can round across a triangle's edge, and then a
    # no-move warp would leave pinholes.
    yaw = np.radians(column_yaws(w))
    pitch = np.radians(row_pitches(h))[:, None]
    a = math.radians(yaw_deg)
    towards = (step * math.cos(a), step * math.sin(a))
    u, v = np.empty((h, w)), np.empty((h, w))
    key = np.empty((h, w), np.float32)
    # In bands: the temporaries stay in cache (and are not mapped afresh each time).
    for r0 in range(0, h, BAND_ROWS):
        rows = slice(r0, r0 + BAND_ROWS)
        u[rows], v[rows], key[rows] = _project_rows(depth[rows], pitch[rows], yaw, towards, h, w)
    return u, v, key


def _project_rows(depth, pitch, yaw, towards, h: int, w: int):
    far = ~np.isfinite(depth)
    d = np.where(far, 1.0, depth).astype(np.float64)
    cx, cy = np.where(far, 0.0, towards[0]), np.where(far, 0.0, towards[1])
    cp = np.cos(pitch)
    qx = d * cp * np.cos(yaw) - cx
    qy = d * cp * np.sin(yaw) - cy
    qz = d * np.sin(pitch)
    # Square roots, not np.hypot: it has no vector loop (ten times slower), and these
    # distances are far from overflowing.
    r2 = qx * qx + qy * qy
    horizontal = np.sqrt(r2)
    u = (np.arctan2(qy, qx) + math.pi) * (w / (2 * math.pi)) - 0.5
    v = (math.pi / 2 - np.arctan2(qz, horizontal)) * (h / math.pi) - 0.5
    return u, v, np.where(far, SKY, np.sqrt(r2 + qz * qz))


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
    # A kept quad may join a far surface to the sky; what it interpolates between them is
    # sky too (no real distance comes anywhere near SKY_FROM).
    depth = np.where(zbuf >= SKY_FROM, np.inf, zbuf).astype(np.float32)
    depth[holes] = np.nan
    stretch[holes] = 1.0
    return DepthWarp(out, depth, holes, stretch)
