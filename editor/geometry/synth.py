"""A procedural 3-D world, ray cast into equirectangular panoramas from any position.

It is the editor's built-in demo world and the ground truth for tests and
benchmarks: the true view from every position is known. Units are sphere
radii (the warp's unit); the camera is `camera_height` above a textured floor,
with pillars, boxes and rocks at various distances and a sky (with distant
mountains) at infinity. Everything is deterministic for a seed.

`render_proxy_world` renders the warp's own proxy geometry (a textured unit
sphere, optionally with a floor disk), for which a warp is exact up to
sampling — the test of the geometry against an independent ray caster.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .equirect import column_yaws, row_pitches
from .camera import DEFAULT_CAMERA_HEIGHT

SKY, FLOOR, PILLAR, BOX, ROCK = 0, 1, 2, 3, 4
LABELS = {SKY: "sky", FLOOR: "floor", PILLAR: "pillar", BOX: "box", ROCK: "rock"}
BAND, TILE = 32, 128  # rays per tile side: rows, columns
FOG = np.array([0.88, 0.80, 0.72])  # BGR haze towards the horizon
SUN = np.array([0.45, -0.55, 0.70]) / np.linalg.norm([0.45, -0.55, 0.70])


@dataclass(frozen=True)
class Render:
    image: np.ndarray   # H×W×3 uint8, BGR (OpenCV order, as everywhere in the editor)
    depth: np.ndarray   # H×W float32 distance along the ray (inf for the sky)
    label: np.ndarray   # H×W uint8, see LABELS


@dataclass(frozen=True)
class Pillar:
    x: float
    y: float
    radius: float
    top: float
    color: tuple


@dataclass(frozen=True)
class Box:
    lo: tuple
    hi: tuple
    color: tuple


@dataclass(frozen=True)
class Rock:
    center: tuple
    radius: float
    color: tuple


@dataclass(frozen=True)
class DemoWorld:
    seed: int = 0
    camera_height: float = DEFAULT_CAMERA_HEIGHT
    pillars: tuple = field(default_factory=tuple)
    boxes: tuple = field(default_factory=tuple)
    rocks: tuple = field(default_factory=tuple)

    @classmethod
    def generate(cls, seed: int = 0,
                 camera_height: float = DEFAULT_CAMERA_HEIGHT) -> "DemoWorld":
        rng = np.random.default_rng(seed)
        floor = -camera_height

        def place(min_r, max_r) -> tuple[float, float]:
            # Keep clear of the walkable axes so grid viewpoints rarely start inside things.
            while True:
                r = rng.uniform(min_r, max_r)
                a = rng.uniform(0, 2 * math.pi)
                x, y = r * math.cos(a), r * math.sin(a)
                if min(abs(x % 0.35 - 0.175), abs(y % 0.35 - 0.175)) < 0.1:
                    return x, y

        def color(base, spread=0.12):
            return tuple(float(np.clip(c + rng.uniform(-spread, spread), 0, 1)) for c in base)

        pillars = tuple(Pillar(*place(0.7, 2.6), radius=float(rng.uniform(0.05, 0.09)),
                               top=float(rng.uniform(0.5, 1.2)), color=color((0.78, 0.74, 0.68)))
                        for _ in range(7))
        boxes = []
        for _ in range(5):
            x, y = place(0.6, 2.4)
            sx, sy, sz = rng.uniform(0.08, 0.2, 3)
            boxes.append(Box((x - sx, y - sy, floor), (x + sx, y + sy, floor + 2 * sz),
                             color((0.35, 0.45, 0.75), 0.2)))
        rocks = []
        for _ in range(6):
            x, y = place(0.5, 2.2)
            r = float(rng.uniform(0.06, 0.14))
            rocks.append(Rock((x, y, floor + 0.4 * r), r, color((0.45, 0.40, 0.33), 0.08)))
        return cls(seed, camera_height, pillars, tuple(boxes), tuple(rocks))

    @functools.cached_property
    def bounds(self):
        return _bounds(self)


def _hash2(i, j):
    return np.modf(np.sin(i * 12.9898 + j * 78.233) * 43758.5453)[0] % 1.0


def sky_color(dx, dy, dz, seed: int = 0):
    """Sky, sun, clouds and distant mountains: a function of direction only."""
    elev = np.clip(dz, -1, 1)
    t = np.clip(elev, 0, 1)[..., None] ** 0.6
    horizon, zenith = np.array([0.92, 0.82, 0.72]), np.array([0.85, 0.55, 0.25])  # BGR
    col = horizon * (1 - t) + zenith * t
    sun = np.clip(dx * SUN[0] + dy * SUN[1] + dz * SUN[2], 0, 1)
    glow = sun[..., None]
    col = col + np.array([0.7, 0.9, 1.0]) * (glow ** 300 * 3.0 + glow ** 8 * 0.25)
    yaw = np.arctan2(dy, dx)
    clouds = np.clip(np.sin(yaw * 5 + seed + 3 * elev) * np.sin(yaw * 3 - 7 * elev + 1.3) - 0.2, 0, 1)
    clouds = (clouds * np.clip(elev * 4, 0, 1) * np.clip(1.5 - elev * 2, 0, 1))[..., None]
    col = col * (1 - 0.6 * clouds) + 0.95 * 0.6 * clouds
    ridge = 0.05 + 0.04 * np.sin(3 * yaw + seed) * np.sin(7 * yaw + 1.7) + 0.015 * np.sin(17 * yaw)
    mountain = (elev < ridge)[..., None]
    shade = np.clip(0.5 + 0.5 * np.cos(5 * yaw + 2 * seed), 0, 1)[..., None]
    mcol = np.array([0.55, 0.55, 0.5]) * (0.75 + 0.25 * shade)
    return np.where(mountain, mcol, col)


def floor_color(x, y):
    """Stone tiles of 0.25 radius with grout and per-tile tint."""
    s = 0.25
    i, j = np.floor(x / s), np.floor(y / s)
    fx, fy = x / s - i, y / s - j
    tint = _hash2(i, j)
    grout = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy))
    g = np.clip(grout / 0.04, 0, 1)[..., None]
    stone = np.array([0.42, 0.55, 0.62]) + (tint[..., None] - 0.5) * np.array([0.18, 0.16, 0.12])
    stone = stone * (0.9 + 0.1 * np.sin(x * 23.0 + np.sin(y * 17.0))[..., None])
    return stone * g + np.array([0.2, 0.22, 0.25]) * (1 - g)


def _bounds(world: DemoWorld):
    """Bounding spheres of the objects for culling rays: a mask of each kind (pillars,
    boxes, rocks), the index within the kind, centres and radii."""
    floor = -world.camera_height
    out = []
    for k, p in enumerate(world.pillars):
        half = (p.top - floor) / 2
        out.append((PILLAR, k, (p.x, p.y, floor + half), math.hypot(p.radius, half)))
    for k, b in enumerate(world.boxes):
        out.append((BOX, k, tuple((lo + hi) / 2 for lo, hi in zip(b.lo, b.hi)),
                    math.dist(b.lo, b.hi) / 2))
    for k, r in enumerate(world.rocks):
        out.append((ROCK, k, r.center, r.radius))
    kinds = np.array([b[0] for b in out])
    index = np.array([b[1] for b in out])
    centre = np.array([b[2] for b in out], float).reshape(-1, 3)
    # A margin well above rounding, so culling never drops a ray the exact test would hit.
    radius = np.array([b[3] for b in out], float) * (1 + 1e-6) + 1e-6
    return [kinds == kind for kind in (PILLAR, BOX, ROCK)], index, centre, radius


def _subset(kinds, index, keep):
    """The objects kept by a cull, as (pillars, boxes, rocks) index tuples."""
    return tuple(tuple(index[keep & of_kind].tolist()) for of_kind in kinds)


def _cull_view(world: DemoWorld, ox, oy, oz, dx, dy, dz):
    """Objects whose bounding sphere lies in the cone of these rays from one eye point."""
    kinds, index, centre, radius = world.bounds
    # Any axis gives a valid cone (spread is measured from it); the mean is a tight one.
    axis = np.array([dx.sum(), dy.sum(), dz.sum()])
    norm = np.linalg.norm(axis)
    axis = axis / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
    spread = np.arccos(np.clip((dx * axis[0] + dy * axis[1] + dz * axis[2]).min(), -1, 1))
    v = centre - np.array([ox, oy, oz])
    dist = np.linalg.norm(v, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        off = np.arccos(np.clip(v @ axis / dist, -1, 1))
        reach = np.arcsin(np.clip(radius / dist, 0, 1))
    return _subset(kinds, index, (dist <= radius) | (off <= spread + reach + 1e-6))


# Two directions across the sun's rays: shadow rays are culled in that plane.
_ACROSS = np.linalg.svd(SUN[None, :])[2][1:]


def _cull_sun(world: DemoWorld, px, py, pz):
    """Objects that can shadow any of these points: their bounding disk seen along the sun."""
    kinds, index, centre, radius = world.bounds
    keep = np.ones(len(index), bool)
    c_along, c_across = centre @ SUN, centre @ _ACROSS.T
    along = px * SUN[0] + py * SUN[1] + pz * SUN[2]
    keep &= along.min() <= c_along + radius  # the sphere is not behind all points
    for axis, e in enumerate(_ACROSS):
        u = px * e[0] + py * e[1] + pz * e[2]
        keep &= (u.min() <= c_across[:, axis] + radius) & (u.max() >= c_across[:, axis] - radius)
    return _subset(kinds, index, keep)


def _intersect_world(world: DemoWorld, ox, oy, oz, dx, dy, dz, objects=None):
    """Nearest hit of rays from (ox, oy, oz): (t, label, normal xyz, object index).

    `objects` (pillar, box, rock index tuples) limits the objects tested, to those a
    cull found reachable; the floor is always tested.
    """
    if objects is None:
        objects = tuple(tuple(range(len(o))) for o in (world.pillars, world.boxes, world.rocks))
    shape = dx.shape
    best = np.full(shape, np.inf)
    label = np.zeros(shape, np.uint8)
    nx, ny, nz = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    index = np.full(shape, -1, np.int32)
    floor = -world.camera_height
    with np.errstate(divide="ignore", invalid="ignore"):
        tf = np.where(dz < -1e-9, (floor - oz) / dz, np.inf)
    hit = (tf > 1e-6) & (tf < best)
    best = np.where(hit, tf, best)
    label[hit] = FLOOR
    nz[hit] = 1.0
    a = dx * dx + dy * dy
    for k in objects[0]:
        p = world.pillars[k]
        ex, ey = ox - p.x, oy - p.y
        b = ex * dx + ey * dy
        c = ex * ex + ey * ey - p.radius ** 2
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(disc)) / a
        z = oz + t * dz
        hit = (disc > 0) & (t > 1e-6) & (t < best) & (z >= floor) & (z <= p.top)
        best = np.where(hit, t, best)
        label[hit], index[hit] = PILLAR, k
        nx = np.where(hit, (ex + t * dx) / p.radius, nx)
        ny = np.where(hit, (ey + t * dy) / p.radius, ny)
        nz = np.where(hit, 0.0, nz)
    for k in objects[1]:
        bx = world.boxes[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = [(lo - o) / d for lo, o, d in zip(bx.lo, (ox, oy, oz), (dx, dy, dz))]
            t1 = [(hi - o) / d for hi, o, d in zip(bx.hi, (ox, oy, oz), (dx, dy, dz))]
        tn = [np.minimum(u, v) for u, v in zip(t0, t1)]
        tx = [np.maximum(u, v) for u, v in zip(t0, t1)]
        tnear = np.maximum(np.maximum(tn[0], tn[1]), tn[2])
        tfar = np.minimum(np.minimum(tx[0], tx[1]), tx[2])
        hit = (tnear <= tfar) & (tnear > 1e-6) & (tnear < best)
        best = np.where(hit, tnear, best)
        label[hit], index[hit] = BOX, k
        for axis, n in enumerate((nx, ny, nz)):
            d = (dx, dy, dz)[axis]
            face = hit & (tnear == tn[axis])
            n[hit] = 0.0
            n[face] = -np.sign(d[face])
    for k in objects[2]:
        r = world.rocks[k]
        ex, ey, ez = ox - r.center[0], oy - r.center[1], oz - r.center[2]
        b = ex * dx + ey * dy + ez * dz
        c = ex * ex + ey * ey + ez * ez - r.radius ** 2
        disc = b * b - c
        with np.errstate(invalid="ignore"):
            t = -b - np.sqrt(disc)
        z = oz + t * dz
        hit = (disc > 0) & (t > 1e-6) & (t < best) & (z >= floor)
        best = np.where(hit, t, best)
        label[hit], index[hit] = ROCK, k
        nx = np.where(hit, (ex + t * dx) / r.radius, nx)
        ny = np.where(hit, (ey + t * dy) / r.radius, ny)
        nz = np.where(hit, (ez + t * dz) / r.radius, nz)
    return best, label, (nx, ny, nz), index


def _shade(world: DemoWorld, ox, oy, oz, dx, dy, dz):
    # Rays from one eye point: only objects in their cone are tested (a tile of the
    # panorama sees few), which makes supersampling affordable; the results are the same.
    seen = _cull_view(world, ox, oy, oz, dx, dy, dz)
    t, label, (nx, ny, nz), index = _intersect_world(world, ox, oy, oz, dx, dy, dz, seen)
    with np.errstate(invalid="ignore"):
        hx, hy, hz = ox + t * dx, oy + t * dy, oz + t * dz
    solid = label != SKY
    col = sky_color(dx, dy, dz, world.seed) if not solid.all() else np.empty(dx.shape + (3,))
    if solid.any():
        hxs, hys, hzs = hx[solid], hy[solid], hz[solid]
        base = np.zeros(hxs.shape + (3,))
        lab, idx = label[solid], index[solid]
        fl = lab == FLOOR
        base[fl] = floor_color(hxs[fl], hys[fl])
        for k in seen[0]:
            p = world.pillars[k]
            m = (lab == PILLAR) & (idx == k)
            ang = np.arctan2(hys[m] - p.y, hxs[m] - p.x)
            flute = 0.85 + 0.15 * np.cos(10 * ang)
            ring = 0.9 + 0.1 * np.cos(hzs[m] * 40.0)
            base[m] = np.array(p.color) * (flute * ring)[:, None]
        for k in seen[1]:
            bx = world.boxes[k]
            m = (lab == BOX) & (idx == k)
            stripe = 0.85 + 0.15 * np.sign(np.sin((hxs[m] + hys[m] + hzs[m]) * 30.0))
            base[m] = np.array(bx.color) * stripe[:, None]
        for k in seen[2]:
            r = world.rocks[k]
            m = (lab == ROCK) & (idx == k)
            grain = 0.85 + 0.15 * np.sin(hxs[m] * 41 + np.sin(hys[m] * 37) * 2 + hzs[m] * 29)
            base[m] = np.array(r.color) * grain[:, None]
        n = np.stack([nx[solid], ny[solid], nz[solid]], -1)
        lambert = np.clip(n @ SUN, 0, 1)
        # Shadows: a ray towards the sun from each lit hit point.
        eps = 1e-4
        lit = lambert > 0
        shadow = np.ones_like(lambert)
        if lit.any():
            px, py, pz = (hxs[lit] + n[lit, 0] * eps, hys[lit] + n[lit, 1] * eps,
                          hzs[lit] + n[lit, 2] * eps)
            casters = _cull_sun(world, px, py, pz)
            if any(casters):  # the floor casts no shadow: without casters all is lit
                st, _, _, _ = _intersect_world(
                    world, px, py, pz, np.full(lit.sum(), SUN[0]),
                    np.full(lit.sum(), SUN[1]), np.full(lit.sum(), SUN[2]), casters)
                shadow[lit] = np.where(np.isfinite(st) & (st > 0), 0.0, 1.0)
        light = 0.35 + 0.75 * lambert * shadow
        shaded = base * light[:, None]
        fog = (1 - np.exp(-t[solid] / 9.0))[:, None]
        col[solid] = shaded * (1 - fog) + FOG * fog
    return col, t, label


def _render(shade_fn, width: int, supersample: int):
    """Shade rays tile by tile, supersample² rays a pixel, averaged (depth and label are
    one ray's, at or next to each pixel's centre)."""
    if width < 4 or width % 2:
        raise ValueError(f"width must be an even number ≥ 4, got {width}")
    ss = max(1, int(supersample))
    w, h = width * ss, width * ss // 2
    yaw = np.radians(column_yaws(w))[None, :]
    pitches = np.radians(row_pitches(h))[:, None]
    image = np.empty((h // ss, width, 3), np.float32)
    depth = np.empty((h // ss, width), np.float32)
    label = np.empty((h // ss, width), np.uint8)
    cy, sy = np.cos(yaw), np.sin(yaw)
    band = ss * max(1, BAND // ss)  # whole output rows, so each band is downscaled alone
    for r0 in range(0, h, band):
        rows = slice(r0, min(r0 + band, h))
        cp, sp = np.cos(pitches[rows]), np.sin(pitches[rows])
        n = rows.stop - rows.start
        col_b = np.empty((n, w, 3), np.float32)
        t_b = np.empty((n, w), np.float32)
        lab_b = np.empty((n, w), np.uint8)
        for c0 in range(0, w, TILE):
            cols = slice(c0, min(c0 + TILE, w))
            dx, dy = cp * cy[:, cols], cp * sy[:, cols]
            dz = np.broadcast_to(sp, dx.shape)
            col_b[:, cols], t_b[:, cols], lab_b[:, cols] = shade_fn(dx, dy, dz)
        out = slice(r0 // ss, rows.stop // ss)
        if ss > 1:
            image[out] = cv2.resize(col_b, (width, n // ss), interpolation=cv2.INTER_AREA)
            centre = (slice(ss // 2, None, ss), slice(ss // 2, None, ss))
            depth[out], label[out] = t_b[centre], lab_b[centre]
        else:
            image[out], depth[out], label[out] = col_b, t_b, lab_b
    img8 = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    return Render(img8, depth, label)


# The built-in demo world's antialiasing, rays per pixel side. At 2048 on a 2-core machine
# 2 takes ~2 s, what 1 took before culling; 3 takes ~4.5 s, doubling the editor's first
# render for a smaller further gain. Ground-truth tests keep render_demo's default of 1.
DEMO_SUPERSAMPLE = 2


def render_demo(x: float = 0.0, y: float = 0.0, width: int = 2048, seed: int = 0,
                camera_height: float = DEFAULT_CAMERA_HEIGHT, supersample: int = 1) -> Render:
    """The demo world seen from (x, y), as a width × width/2 panorama."""
    world = DemoWorld.generate(seed, camera_height)
    return _render(lambda dx, dy, dz: _shade(world, float(x), float(y), 0.0, dx, dy, dz),
                   width, supersample)


def proxy_texture(dx, dy, dz):
    """A smooth colourful pattern on the unit sphere (a function of direction)."""
    yaw = np.arctan2(dy, dx)
    pitch = np.arcsin(np.clip(dz, -1, 1))
    b = 0.5 + 0.4 * np.sin(6 * yaw) * np.cos(5 * pitch)
    g = 0.5 + 0.4 * np.sin(9 * pitch + 2 * yaw)
    r = 0.5 + 0.4 * np.cos(4 * yaw - 3 * pitch) * np.cos(2 * pitch)
    return np.stack([b, g, r], -1)


def render_proxy_world(x: float = 0.0, y: float = 0.0, width: int = 512,
                       camera_height: float | None = None) -> Render:
    """The warp's proxy, ray cast independently: textured unit sphere (+ floor disk)."""
    ox, oy = float(x), float(y)

    def shade(dx, dy, dz):
        # Ray-sphere by the textbook quadratic a t² + b t + c = 0.
        a = dx * dx + dy * dy + dz * dz
        b = 2 * (ox * dx + oy * dy)
        c = ox * ox + oy * oy - 1.0
        t = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
        hx, hy, hz = ox + t * dx, oy + t * dy, t * dz
        label = np.full(dx.shape, SKY, np.uint8)
        if camera_height is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                tf = np.where(dz < 0, -camera_height / dz, np.inf)
            fx, fy = ox + tf * dx, oy + tf * dy
            on_floor = (dz < 0) & (fx * fx + fy * fy + camera_height ** 2 <= 1.0)
            t = np.where(on_floor, tf, t)
            hx, hy = np.where(on_floor, fx, hx), np.where(on_floor, fy, hy)
            hz = np.where(on_floor, -camera_height, hz)
            label[on_floor] = FLOOR
        norm = np.sqrt(hx * hx + hy * hy + hz * hz)
        col = proxy_texture(hx / norm, hy / norm, hz / norm)
        if camera_height is not None:
            tiles = 0.8 + 0.2 * np.cos(hx * 20) * np.cos(hy * 20)
            col = np.where(label[..., None] == FLOOR, col * tiles[..., None], col)
        return col, t, label

    return _render(shade, width, 1)
