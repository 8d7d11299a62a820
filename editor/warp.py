"""The viewpoint warp: the panorama seen after moving the viewer.

The scene is modelled by a proxy surface around the old viewpoint (the
origin): ``"sphere"`` is the unit sphere (the paper's model); ``"floor"`` is
the unit sphere cut by a flat floor at z = −camera_height. For each output
pixel we cast the ray from the new viewpoint, intersect the proxy exactly and
look up the old panorama in the direction of the hit point.

Speed comes from structure: the geometry depends on yaw only through the
angle relative to the motion, so one traced map per (size, step, proxy) serves
every yaw. A whole number of pixel columns is a roll; the fraction of a column
left is a linear interpolation between neighbouring columns, about 0.01 px off
the exact trace at most (the few pixels where it would be worse are traced; see
_hard_pixels and tests/test_warp.py). The map is mirror-symmetric about the
direction of motion (half is traced), and sampling is OpenCV's fixed-point
``remap``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from threading import Lock

import cv2
import numpy as np

from .base.errors import BadInput
from .geometry.equirect import (PAD, SamplingMap, check_panorama, column_yaws, row_pitches, sample,
                                sample_bands, sample_shifted)
from .geometry.camera import (CAMERA_HEIGHT_RANGE, DEFAULT_CAMERA_HEIGHT,  # noqa: F401 (API)
                              camera_height_problem)
from .geometry.perspective import perspective_view, view_directions  # noqa: F401  (public API)

SURFACES = ("sphere", "floor")  # the proxies traced here (reprojection.PROXIES adds depth)
class WarpParameterError(BadInput, ValueError):
    """A step, proxy or camera height outside what the geometry allows."""


@dataclass(frozen=True)
class Proxy:
    """The proxy surface: a unit sphere, optionally with a floor at z = −camera_height."""

    kind: str = "sphere"
    camera_height: float | None = None

    @classmethod
    def make(cls, kind: str = "sphere", camera_height: float | None = None) -> "Proxy":
        if kind not in SURFACES:
            raise WarpParameterError(f"proxy must be one of {', '.join(SURFACES)}, got {kind!r}")
        if kind == "sphere":
            return cls("sphere", None)
        h = DEFAULT_CAMERA_HEIGHT if camera_height is None else camera_height
        if problem := camera_height_problem(h):
            raise WarpParameterError(problem)
        return cls("floor", float(h))


def check_step(step: float) -> float:
    step = float(step)
    if not (0.0 <= step < 1.0) or not math.isfinite(step):
        raise WarpParameterError(f"step must be in [0, 1) of the sphere radius, got {step}")
    return step


def trace(dx, dy, dz, cx, cy, proxy: Proxy):
    """Hit points on the proxy of rays from viewpoint (cx, cy, 0) in directions d.

    `d` must be unit vectors (arrays broadcast). Returns (px, py, pz, stretch):
    the hit point, whose direction from the origin is where the old panorama is
    looked up, and the ratio of the solid angle the surface patch subtends at
    the old viewpoint to the one it subtends at the new viewpoint (< 1: the warp
    magnifies there and detail is missing).
    """
    # Sphere: |c + t d| = 1 with |d| = 1 -> t = -c·d + sqrt((c·d)^2 - |c|^2 + 1).
    b = cx * dx + cy * dy
    root = np.sqrt(b * b - (cx * cx + cy * cy) + 1.0)
    t = root - b
    px, py, pz = cx + t * dx, cy + t * dy, t * dz
    # dΩ = dA·cos(incidence)/r²: at the origin r = 1 and cos = 1, at c cos = p·d = root.
    stretch = t * t / root
    if proxy.kind == "floor":
        h = float(proxy.camera_height or 0.0)  # Proxy.make gives every floor its height
        with np.errstate(divide="ignore", invalid="ignore"):
            tf = np.where(dz < 0, h / np.maximum(-dz, 1e-12), np.inf)
            fx, fy = cx + tf * dx, cy + tf * dy
            r2 = fx * fx + fy * fy + h * h
            on_floor = (dz < 0) & (r2 <= 1.0)
            rq = np.sqrt(np.where(on_floor, r2, 1.0))
            floor_stretch = (tf / rq) ** 3  # (h/|q|^3) / (h/tf^3)
        px = np.where(on_floor, fx, px)
        py = np.where(on_floor, fy, py)
        pz = np.where(on_floor, -h, pz)
        stretch = np.where(on_floor, floor_stretch, stretch)
    return px, py, pz, stretch


BAND = 32  # rows per band: small temporaries are reused instead of page-faulted anew


def _wrap_degrees(a):
    """Wrap to [-180, 180) without the (slow) float modulo."""
    a = np.where(a >= 180.0, a - np.float32(360.0), a)
    return np.where(a < -180.0, a + np.float32(360.0), a)


def _trace_relative(pitch, yaw, step: float, proxy: Proxy):
    """Source yaw offset and pitch (degrees) and stretch, in float32, of the output
    directions at `pitch` and `yaw` (degrees, broadcast) relative to a motion along yaw 0."""
    p, y = np.radians(pitch).astype(np.float32), np.radians(yaw).astype(np.float32)
    cp = np.cos(p)
    px, py, pz, st = trace(cp * np.cos(y), cp * np.sin(y), np.sin(p), np.float32(step),
                           np.float32(0.0), proxy)
    off = _wrap_degrees(np.degrees(np.arctan2(py, px)) - np.asarray(yaw, np.float32))
    return off, np.degrees(np.arctan2(pz, np.hypot(px, py))), st


def _relative_maps(height: int, width: int, step: float, proxy: Proxy, shift: float):
    """Source yaw offset (degrees), source pitch and stretch for motion along yaw 0.

    Columns are at yaw (x + 0.5 - shift)·Δ - 180. With shift 0 the columns are
    symmetric about yaw 0 and only the eastern half is traced.
    """
    pitches = row_pitches(height)[:, None]
    yaws = column_yaws(width, shift)
    symmetric = shift == 0.0 and width % 2 == 0
    half = width // 2
    if symmetric:
        yaws = yaws[half:]
    yaws = yaws[None, :]
    offset = np.empty((height, width), np.float32)
    src_pitch = np.empty((height, width), np.float32)
    stretch = np.empty((height, width), np.float32)
    for r0 in range(0, height, BAND):
        rows = slice(r0, min(r0 + BAND, height))
        off, pit, st = _trace_relative(pitches[rows], yaws, step, proxy)
        if symmetric:
            offset[rows, half:] = off
            offset[rows, :half] = -off[:, ::-1]
            src_pitch[rows, half:] = pit
            src_pitch[rows, :half] = pit[:, ::-1]
            stretch[rows, half:] = st
            stretch[rows, :half] = st[:, ::-1]
        else:
            offset[rows], src_pitch[rows], stretch[rows] = off, pit, st
    return offset, src_pitch, stretch


POLE_BOX = 10  # half-size (px) of the box traced around the old zenith and nadir, per unit of
# magnification there: the interpolation error falls as magnification / distance, to < 0.01 px


def _hard_pixels(src_pitch, step: float, proxy: Proxy):
    """Flat indices of the pixels that yaws off the pixel grid trace instead of interpolating.

    Column 0, whose column before is across the seam of the yaw-0 maps (straight behind):
    in the rows that see past the old viewpoint's poles, yaw offsets wrap by 360° there.
    Around the rays to the old zenith and nadir (straight behind too), where the source yaw
    turns on the spot. And where the floor's rim (a kink in the geometry, a jump in the
    stretch) passes between a column and the one before.
    """
    height, width = src_pitch.shape
    hard = np.zeros((height, width), bool)
    hard[:, 0] = True
    floor_h = float(proxy.camera_height or 0.0)  # set for every floor proxy
    for z in (1.0, -1.0 if proxy.kind == "sphere" else -floor_h):
        # The point (0, 0, z) is seen at pitch atan2(z, step), from hypot(step, z) away and
        # obliquely: it is magnified hypot(step, z) / |z| across the line of sight.
        size = math.ceil(POLE_BOX * math.hypot(step, z) / abs(z))
        row = round((90.0 - math.degrees(math.atan2(z, step))) * height / 180.0)
        hard[max(0, row - size):row + size + 1, np.arange(-size, size + 1) % width] = True
    if proxy.kind == "floor":
        # Floor hits are below the rim's pitch, sphere hits above (at it, either: rounding).
        lo, hi = (np.float32(-math.degrees(math.asin(floor_h)) + d)
                  for d in (-1e-3, 1e-3))
        rows = np.flatnonzero((src_pitch.min(axis=1) < hi) & (src_pitch.max(axis=1) > lo))
        floor, wall = src_pitch[rows] < lo, src_pitch[rows] > hi
        hard[rows] |= ~(floor & np.roll(floor, 1, axis=1) | wall & np.roll(wall, 1, axis=1))
        hard[:, width // 2] = True  # rows straight ahead can touch the rim between two columns
    return np.flatnonzero(hard)


def _hard_traced(maps, frac: float, step: float, proxy: Proxy):
    """The hard pixels of `maps`: rows, columns, and the relative maps traced at x - frac."""
    height, width = maps[0].shape
    r, c = np.divmod(maps[3], width)
    return r, c, _trace_relative(row_pitches(height)[r], column_yaws(width, frac)[c], step, proxy)


def _rows_at(maps, rows: slice, frac: float, hard, wanted=(0, 1)):
    """`rows` of the relative maps `wanted` (0 offset, 1 pitch, 2 stretch), each column x
    taken at x - frac: interpolated linearly from column x - 1, but the `hard` pixels
    (_hard_traced) are traced. Offsets need no unwrapping: they jump by 360° only across
    the traced seam.
    """
    out = [maps[i][rows] for i in wanted]
    if not frac:
        return out
    for k, a in enumerate(out):
        d = np.empty_like(a)  # a[x - 1] - a[x], columns wrapping around
        np.subtract(a[:, :-1], a[:, 1:], out=d[:, 1:])
        np.subtract(a[:, -1:], a[:, :1], out=d[:, :1])
        d *= np.float32(frac)
        d += a
        out[k] = d
    r, c, exact = hard
    lo, hi = np.searchsorted(r, (rows.start, rows.stop))
    for o, i in zip(out, wanted):
        o[r[lo:hi] - rows.start, c[lo:hi]] = exact[i][lo:hi]
    return out


def _table_bands(maps, roll: int = 0, frac: float = 0.0, step: float = 0.0,
                 proxy: Proxy | None = None):  # None: the sphere
    """Fixed-point remap tables of the relative maps at a yaw of roll + frac columns, as
    (rows, map1, map2) bands in the maps' column order: output column x is column x - roll."""
    height, width = maps[0].shape
    columns = ((np.arange(width) + roll) % width).astype(np.float32)[None, :]
    px_per_deg = np.float32(width / 360.0)
    rows_per_deg = np.float32(height / 180.0)
    w = np.float32(width)
    hard = _hard_traced(maps, frac, step, proxy or Proxy.make()) if frac else None
    for r0 in range(0, height, BAND):
        rows = slice(r0, min(r0 + BAND, height))
        off, pit = _rows_at(maps, rows, frac, hard)
        u = off * px_per_deg  # in place from here on: fewer passes over the band
        u += columns
        np.add(u, w, out=u, where=u < 0)
        np.subtract(u, w, out=u, where=u >= w)
        u += np.float32(PAD)
        v = np.float32(90.0) - pit
        v *= rows_per_deg
        v += np.float32(PAD - 0.5)
        yield (rows, *cv2.convertMaps(u, v, cv2.CV_16SC2))


def _sampling_map(maps, roll: int = 0, frac: float = 0.0, step: float = 0.0,
                  proxy: Proxy | None = None) -> SamplingMap:
    """Whole fixed-point remap tables of the relative maps at a yaw of roll + frac columns."""
    height, width = maps[0].shape
    map1 = np.empty((height, width, 2), np.int16)
    map2 = np.empty((height, width), np.uint16)
    for rows, m1, m2 in _table_bands(maps, roll, frac, step, proxy):
        map1[rows], map2[rows] = np.roll(m1, roll, axis=1), np.roll(m2, roll, axis=1)
    return SamplingMap(map1, map2, (height, width))


class _LRU:
    """A small thread-safe LRU bounded by total bytes."""

    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        self._items: OrderedDict = OrderedDict()
        self._lock = Lock()

    def get(self, key):
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key][0]
        return None

    def put(self, key, value, nbytes: int):
        with self._lock:
            self._items[key] = (value, nbytes)
            self._items.move_to_end(key)
            while len(self._items) > 1 and sum(n for _, n in self._items.values()) > self.max_bytes:
                self._items.popitem(last=False)

    def clear(self):
        with self._lock:
            self._items.clear()


_relative_cache = _LRU(400 * 2**20)
_sampling_cache = _LRU(300 * 2**20)
_seen_once: set = set()


def clear_caches() -> None:
    """Forget every cached map (benchmarks use this to time a cold warp)."""
    _relative_cache.clear()
    _sampling_cache.clear()
    _seen_once.clear()


def _split_yaw(yaw_deg: float, width: int) -> tuple[int, float]:
    """Yaw in pixel columns as an integer roll plus a fractional shift in [0, 1)."""
    columns = (float(yaw_deg) % 360.0) * width / 360.0
    whole = math.floor(columns + 1e-6)
    frac = columns - whole
    if frac < 1e-6:
        frac = 0.0
    return whole % width, round(frac, 6)


def _relative(height, width, step, proxy, frac=0.0):
    """The cached relative maps (offset, pitch, stretch) and their hard pixels."""
    key = (height, width, step, proxy, frac)
    maps = _relative_cache.get(key)
    if maps is None:
        maps = _relative_maps(height, width, step, proxy, frac)
        maps += (_hard_pixels(maps[1], step, proxy),)
        _relative_cache.put(key, maps, sum(m.nbytes for m in maps))
    return maps


def warp_sampling_map(shape, yaw_deg: float, step: float, proxy: str = "sphere",
                      camera_height: float | None = None) -> SamplingMap:
    """The cached remap tables of a warp for panoramas of `shape`.

    Tables for a whole-column yaw are the yaw-0 tables rolled: the fractional parts
    (map2) move with the columns and the integer x (map1) gains the shift, so a new yaw
    costs a few integer passes rather than a trace. A yaw off the pixel grid gets tables
    of its own, interpolated from the yaw-0 relative maps (a few passes over them, and a
    trace of their hard pixels only).
    """
    height, width = shape[:2]
    prox = Proxy.make(proxy, camera_height)
    step = check_step(step)
    roll, frac = _split_yaw(yaw_deg, width)
    key = (height, width, step, prox, frac, roll)
    smap = _sampling_cache.get(key)
    if smap is not None:
        return smap
    if frac or not roll:
        smap = _sampling_map(_relative(height, width, step, prox), roll, frac, step, prox)
    else:
        base = warp_sampling_map(shape, 0.0, step, proxy, camera_height)
        map1 = np.roll(base.map1, roll, axis=1)
        x = map1[..., 0]
        x += np.int16(roll)
        np.subtract(x, np.int16(width), out=x, where=x >= width + PAD)
        smap = SamplingMap(map1, np.roll(base.map2, roll, axis=1), (height, width))
    _sampling_cache.put(key, smap, smap.nbytes)
    return smap


def source_directions(shape, yaw_deg: float, step: float, proxy: str = "sphere",
                      camera_height: float | None = None):
    """Source (yaw, pitch) in degrees that each output pixel of a warp looks up.

    Traced at every yaw (off the pixel grid, the warp's tables interpolate these, to about
    0.01 px). Each fraction of a column costs a trace and a cached map, so this is for
    checks, not for interactive use.
    """
    height, width = shape[:2]
    prox = Proxy.make(proxy, camera_height)
    roll, frac = _split_yaw(yaw_deg, width)
    offset, src_pitch = _relative(height, width, check_step(step), prox, frac)[:2]
    out_yaw = column_yaws(width)[None, :].astype(np.float32)
    return _wrap_degrees(out_yaw + np.roll(offset, roll, axis=1)), np.roll(src_pitch, roll, axis=1)


def warp_panorama(image: np.ndarray, yaw_deg: float, step: float, proxy: str = "sphere",
                  camera_height: float | None = None,
                  depth: np.ndarray | None = None) -> np.ndarray:
    """The panorama seen from the viewpoint moved by `step` towards `yaw_deg`.

    Same shape and dtype as `image` (uint8, uint16 or float32; 1, 3 or 4 channels). With
    proxy "depth", `depth` (the ray distance of each pixel) gives the geometry: the image of
    `reprojection.reproject_panorama`, which also gives its holes (0 here), warped depth and
    stretch.
    """
    if proxy == "depth" or depth is not None:
        from .geometry.reprojection import reproject_panorama  # it builds on this module
        return reproject_panorama(image, yaw_deg, step, proxy, camera_height, depth).image
    check_panorama(image)
    if float(step) == 0.0:
        check_step(step)
        Proxy.make(proxy, camera_height)
        return image.copy()
    height, width = image.shape[:2]
    prox, step = Proxy.make(proxy, camera_height), check_step(step)
    roll, frac = _split_yaw(yaw_deg, width)
    key = (height, width, step, prox, frac, roll)
    if (roll or frac) and _sampling_cache.get(key) is None and key not in _seen_once:
        # A yaw met for the first time gets no tables of its own (met again, it does: the
        # fastest). On the pixel grid: the yaw-0 tables applied to the rolled source. Off
        # it: tables interpolated from the yaw-0 maps, made and used band by band.
        _seen_once.add(key)
        if len(_seen_once) > 256:
            _seen_once.clear()
        if frac:
            return sample_bands(image, _table_bands(_relative(height, width, step, prox), roll,
                                                    frac, step, prox), roll)
        return sample_shifted(image, warp_sampling_map(image.shape, 0.0, step, proxy,
                                                       camera_height), roll)
    smap = warp_sampling_map(image.shape, yaw_deg, step, proxy, camera_height)
    return sample(image, smap)


def stretch_map(shape, yaw_deg: float, step: float, proxy: str = "sphere",
                camera_height: float | None = None) -> np.ndarray:
    """Per output pixel, source solid angle / output solid angle (float32, H×W).

    1 where the warp keeps the sampling density, < 1 where it magnifies (detail
    is missing there), > 1 where it squeezes. Off the pixel grid it is interpolated
    like the warp's tables (to < 0.01 octave).
    """
    height, width = shape[:2]
    prox = Proxy.make(proxy, camera_height)
    step = check_step(step)
    roll, frac = _split_yaw(yaw_deg, width)
    maps = _relative(height, width, step, prox)
    out = np.empty_like(maps[2])
    hard = _hard_traced(maps, frac, step, prox) if frac else None
    for r0 in range(0, height, BAND):
        rows = slice(r0, min(r0 + BAND, height))
        out[rows] = np.roll(_rows_at(maps, rows, frac, hard, (2,))[0], roll, axis=1)
    return out


def stretch_to_image(stretch: np.ndarray) -> np.ndarray:
    """An 8-bit visualisation: 128 = unchanged, darker = magnified, brighter = squeezed.

    Grey level 128 + 64·log2(stretch), so each halving of the solid angle is 64 levels.
    """
    level = 128.0 + 64.0 * np.log2(np.clip(stretch, 1e-3, 1e3))
    return np.clip(np.rint(level), 0, 255).astype(np.uint8)


def stretch_from_image(image: np.ndarray) -> np.ndarray:
    """Inverse of stretch_to_image (to 1/64 octave)."""
    return np.exp2((image.astype(np.float32) - 128.0) / 64.0)
