"""Pinhole views of an equirectangular panorama (the CPU path of the 360° viewer).

A view's rays depend on its pitch, field of view and size; its yaw only adds a
constant to the source longitude. So the source coordinates at yaw 0 are
cached and a change of yaw costs one add and one wrap per pixel.

A new pitch (any diagonal drag) needs new coordinates. For the viewer (`interpolated=True`;
analysis such as the depth model's views keeps the exact trace) they are traced only at
the corners of COARSE × COARSE blocks and interpolated bilinearly between them (the
map is smooth there), and traced exactly in the bands of rows where interpolation would
be poor: found by tracing the blocks' centres too and comparing, which catches the
pole, where longitude turns fast and colatitude has the tip of a cone, and the column
straight behind it, where it wraps. An error counts by how far it moves the point on the
sphere (a longitude error by the cosine of the latitude: near the pole a column is short).
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from .equirect import check_panorama


def _check_view(hfov_deg: float, width: int, height: int) -> None:
    if not (0.0 < hfov_deg < 180.0):
        raise ValueError(f"horizontal field of view must be in (0, 180) degrees, got {hfov_deg}")
    if width < 1 or height < 1:
        raise ValueError(f"view size must be positive, got {width}×{height}")


def _camera_plane(pitch_deg: float, hfov_deg: float, width: int, height: int):
    """The image plane of a view at yaw 0, one unit ahead: per column the rightward
    offset (1, w); per row the forward and upward components (h, 1), pitch applied.

    Camera basis at yaw 0: forward (cos p, 0, sin p), right (0, 1, 0), up (-sin p, 0, cos p).
    """
    focal = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    right = ((np.arange(width, dtype=np.float32) + 0.5 - width / 2.0) / focal)[None, :]
    up = ((height / 2.0 - np.arange(height, dtype=np.float32) - 0.5) / focal)[:, None]
    p = math.radians(pitch_deg)
    fwd = np.float32(math.cos(p)) - up * np.float32(math.sin(p))
    vert = np.float32(math.sin(p)) + up * np.float32(math.cos(p))
    return right, fwd, vert


def view_directions(yaw_deg: float, pitch_deg: float, hfov_deg: float,
                    width: int, height: int) -> np.ndarray:
    """Unit ray directions (height, width, 3) of a pinhole view, world frame."""
    _check_view(hfov_deg, width, height)
    right, fwd, vert = _camera_plane(pitch_deg, hfov_deg, width, height)
    fx, fy, fz = np.broadcast_arrays(fwd, right, vert)
    y = math.radians(yaw_deg)
    x = fx * math.cos(y) - fy * math.sin(y)
    yy = fx * math.sin(y) + fy * math.cos(y)
    d = np.stack([x, yy, fz], -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


BAND = 64  # rows per band, so temporaries stay small and are reused


COARSE = 8         # px between exactly traced samples of a new pitch's map (16 traced every
                   # row of a view near the pole, where colatitude's cone makes blocks poor)
TOLERANCE = 0.15  # px, at a block's middle: where interpolation errs more, rows are traced


def _traced(xs, ys, pitch_deg: float, focal: float, width: int, height: int,
            pano_w: int, pano_h: int):
    """Exact source coordinates (u, v) at view pixel positions xs (columns) × ys (rows),
    yaw 0. Rows past the pole (looking backwards) take longitude in (π/2, 3π/2), u in
    (W/2, 3W/2): their wrap, straight behind, is then not in them and they interpolate;
    _yaw0_maps wraps them. Per row the forward component has one sign, so arctan of a
    ratio does (numpy's arctan2 costs three times as much)."""
    f32 = np.float32
    right = ((np.asarray(xs, f32) + f32(0.5 - width / 2.0)) / f32(focal))[None, :]
    up = ((f32(height / 2.0 - 0.5) - np.asarray(ys, f32)) / f32(focal))[:, None]
    p = math.radians(pitch_deg)
    fwd = f32(math.cos(p)) - up * f32(math.sin(p))
    fwd[fwd == 0] = f32(1e-30)  # the row through the pole: longitude ±π/2 there
    vert = f32(math.sin(p)) + up * f32(math.cos(p))
    u = np.arctan(right / fwd)
    u *= f32(pano_w / (2 * math.pi))
    u += np.where(fwd < 0, f32(pano_w - 0.5), f32(pano_w / 2.0 - 0.5))
    flat = fwd * fwd + right * right  # squared horizontal length
    np.sqrt(flat, out=flat)
    with np.errstate(divide="ignore"):  # straight up or down: ±inf, latitude ±π/2
        np.divide(vert, flat, out=flat)
    v = np.arctan(flat, out=flat)
    v *= f32(-pano_h / math.pi)
    v += f32(pano_h / 2.0 - 0.5)
    # Clamped here, so rows never wrap pole to pole (bilinear between clamped samples stays
    # in range: the interpolated map needs no pass of its own).
    np.clip(v, f32(0.0), f32(pano_h - 1), out=v)
    return u, v


def _exact_coords(pitch_deg, hfov_deg, width, height, pano_w, pano_h):
    right, fwd, vert = _camera_plane(pitch_deg, hfov_deg, width, height)
    right2 = right * right
    u = np.empty((height, width), np.float32)
    v = np.empty((height, width), np.float32)
    u_scale, u_zero = np.float32(pano_w / (2 * math.pi)), np.float32(pano_w / 2.0 - 0.5)
    v_scale, v_zero = np.float32(pano_h / math.pi), np.float32(pano_h / 2.0 - 0.5)
    for r0 in range(0, height, BAND):
        rows = slice(r0, min(r0 + BAND, height))
        f = fwd[rows]
        u[rows] = np.arctan2(right, f) * u_scale + u_zero
        v[rows] = v_zero - np.arctan2(vert[rows], np.sqrt(f * f + right2)) * v_scale
    return u, v


def _interpolated_coords(pitch_deg, hfov_deg, width, height, pano_w, pano_h, out=None):
    """The same coordinates from a traced grid of samples about COARSE apart, bilinear
    between them, and traced exactly in every band of rows where that would be off by
    more than TOLERANCE (on the sphere, in pixels of the panorama's equator). `out`: two
    float32 height×width arrays to write into."""
    focal = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    n_x, n_y = -(-width // COARSE), -(-height // COARSE)
    sx, sy = width / n_x, height / n_y
    # cv2.resize from n samples to `width` pixels puts sample k at pixel (k + ½)·s − ½;
    # the pixels nearer an edge than the first sample are clamped (traced below).
    xs, ys = (np.arange(n_x) + 0.5) * sx - 0.5, (np.arange(n_y) + 0.5) * sy - 0.5
    u_c, v_c = _traced(xs, ys, pitch_deg, focal, width, height, pano_w, pano_h)
    u_out, v_out = out if out is not None else (None, None)
    u = cv2.resize(u_c, (width, height), dst=u_out, interpolation=cv2.INTER_LINEAR)
    v = cv2.resize(v_c, (width, height), dst=v_out, interpolation=cv2.INTER_LINEAR)
    # Where is interpolation poor? Trace the middle of every block and compare it with the
    # mean of the block's corners (what bilinear gives there).
    u_m, v_m = _traced(xs[:-1] + sx / 2, ys[:-1] + sy / 2, pitch_deg, focal, width, height,
                       pano_w, pano_h)
    du = np.abs((u_c[:-1, :-1] + u_c[1:, :-1] + u_c[:-1, 1:] + u_c[1:, 1:]) / 4 - u_m
                + pano_w / 2.0) % pano_w - pano_w / 2.0
    du = np.abs(du) * np.sin(np.float32(math.pi / pano_h) * (v_m + np.float32(0.5)))  # cos(lat)
    dv = np.abs((v_c[:-1, :-1] + v_c[1:, :-1] + v_c[:-1, 1:] + v_c[1:, 1:]) / 4 - v_m)
    poor = ((du > TOLERANCE) | (dv > TOLERANCE)).any(axis=1)
    poor = poor | np.r_[poor[1:], False] | np.r_[False, poor[:-1]]  # and their neighbours
    exact = np.zeros(height + 2, np.int8)  # rows to trace, with a row clear at each end
    edge_y, edge_x = math.ceil(sy / 2 - 0.5), math.ceil(sx / 2 - 0.5)  # clamped rows, columns
    exact[1:1 + edge_y] = exact[1 + height - edge_y:1 + height] = 1
    for band in np.flatnonzero(poor):  # block j spans rows (j + ½)·sy − ½ … (j + 3/2)·sy − ½
        exact[1 + int((band + 0.5) * sy - 0.5):2 + math.ceil((band + 1.5) * sy - 0.5)] = 1
    edges = np.flatnonzero(np.diff(exact[:height + 2]))  # each run of rows traced once
    for r0, r1 in zip(edges[::2], edges[1::2]):
        u[r0:r1], v[r0:r1] = _traced(np.arange(width), np.arange(r0, r1), pitch_deg, focal,
                                     width, height, pano_w, pano_h)
    rows = np.arange(height)
    for cols in (slice(0, edge_x), slice(width - edge_x, width)):
        u[:, cols], v[:, cols] = _traced(np.arange(width)[cols], rows, pitch_deg, focal,
                                         width, height, pano_w, pano_h)
    return u, v


def _interpolates(width: int, height: int) -> bool:
    return width >= 4 * COARSE and height >= 4 * COARSE  # smaller: nothing to gain


def _yaw0_maps(pitch_deg, hfov_deg, width, height, pano_w, pano_h, interpolated, out=None):
    """The source coordinates of a view at yaw 0 (`out`: arrays u, v and a float32 scratch
    array, all height×width, to write into when interpolated)."""
    if interpolated and _interpolates(width, height):
        u, v = _interpolated_coords(pitch_deg, hfov_deg, width, height, pano_w, pano_h,
                                    out[:2] if out is not None else None)
        # Rows past the pole ran to [W, 2W): only rows whose forward component is negative
        # (it does not change along a row), so only they are wrapped; v was clamped as traced.
        behind = _rows_behind(pitch_deg, hfov_deg, width, height)
        if behind.stop > behind.start:
            rows = u[behind]
            _wrapped(rows, 0.0, pano_w, rows, out[2][behind] if out is not None else None)
    else:
        u, v = _exact_coords(pitch_deg, hfov_deg, width, height, pano_w, pano_h)
        np.subtract(u, np.float32(pano_w), out=u, where=u >= np.float32(pano_w))
        np.clip(v, 0.0, np.float32(pano_h - 1), out=v)
    return u, v


def _rows_behind(pitch_deg: float, hfov_deg: float, width: int, height: int) -> slice:
    """The rows of a view whose rays look backwards (past the pole): a run at the top when
    looking up, at the bottom when looking down, none when the pole is out of view. (A row
    at the turn judged either way is wrapped right: the wrap takes W off only past W.)"""
    fwd = _camera_plane(pitch_deg, hfov_deg, width, height)[1][:, 0]  # one value per row
    behind = np.flatnonzero(fwd < 0)
    return slice(int(behind[0]), int(behind[-1]) + 1) if behind.size else slice(0, 0)


def _wrapped(u: np.ndarray, shift: float, pano_w: int, out=None, scratch=None) -> np.ndarray:
    """u + shift (u in [0, 2W − shift)) wrapped back into [0, W] (into `out`, which may be u,
    with a float32 array `scratch`, when given; u = W, where rounding puts it, BORDER_WRAP
    reads as 0). The W to take off is made by a threshold: OpenCV's two vector passes,
    where numpy's masked subtract costs two to four times as much."""
    w = np.float32(pano_w)
    minus = cv2.threshold(u, float(w - np.float32(shift)), -float(w), cv2.THRESH_BINARY,
                          dst=scratch)[1]
    return cv2.addWeighted(u, 1.0, minus, 1.0, float(shift), dst=out)


@lru_cache(maxsize=8)
def _yaw0_coords(pitch_deg: float, hfov_deg: float, width: int, height: int,
                 pano_w: int, pano_h: int, interpolated: bool = False):
    u, v = _yaw0_maps(pitch_deg, hfov_deg, width, height, pano_w, pano_h, interpolated)
    u.flags.writeable = False
    v.flags.writeable = False
    return u, v


def _turned(u0: np.ndarray, yaw_deg: float, pano_w: int, out=None, scratch=None) -> np.ndarray:
    """Yaw-0 longitudes u0 (in [0, W)) turned by `yaw_deg` (see _wrapped)."""
    return _wrapped(u0, float(np.float32((yaw_deg % 360.0) * pano_w / 360.0)), pano_w, out,
                    scratch)


def _key(pano_shape, pitch_deg, hfov_deg, width, height,
         interpolated) -> tuple[float, float, int, int, int, int, bool]:
    _check_view(hfov_deg, width, height)
    pitch_deg = float(np.clip(pitch_deg, -90.0, 90.0))
    return (round(pitch_deg, 4), round(float(hfov_deg), 4), int(width), int(height),
            int(pano_shape[1]), int(pano_shape[0]), bool(interpolated))


def perspective_coords(pano_shape, yaw_deg: float, pitch_deg: float, hfov_deg: float,
                       width: int, height: int, interpolated: bool = False):
    """Source pixel coordinates (u in [0, W), v) of a view into a panorama of `pano_shape`;
    `interpolated`: a new pitch costs a coarse trace (within 0.6 px; the viewer's drag)."""
    key = _key(pano_shape, pitch_deg, hfov_deg, width, height, interpolated)
    u0, v = _yaw0_coords(*key)
    return _turned(u0, yaw_deg, key[4]), v


class ViewSampler:
    """Views drawn again and again (the viewer's drag: a new yaw or pitch each frame), the
    same as perspective_coords/perspective_view(interpolated=True), into arrays it keeps:
    a fresh frame-sized array's pages fault in on first touch (about 1 ms each here, and
    a frame needs five). The last pitch's yaw-0 maps are kept too. A frame it returns is
    valid until the next call but one (frames alternate between two arrays)."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._maps: list[np.ndarray] = []    # yaw-0 u, v; u turned; scratch
        self._frames: list[np.ndarray] = []

    def coords(self, pano_shape, yaw_deg: float, pitch_deg: float, hfov_deg: float,
               width: int, height: int):
        """perspective_coords(…, interpolated=True), in the sampler's arrays."""
        key = _key(pano_shape, pitch_deg, hfov_deg, width, height, True)
        shape = (key[3], key[2])
        if not self._maps or self._maps[0].shape != shape:
            self._maps = [np.empty(shape, np.float32) for _ in range(4)]
            self._key = None
        u0, v, u, scratch = self._maps
        if key != self._key:
            _yaw0_maps(*key, out=(u0, v, scratch))
            self._key = key
        return _turned(u0, yaw_deg, key[4], u, scratch), v

    def view(self, pano: np.ndarray, yaw_deg: float, pitch_deg: float, hfov_deg: float,
             width: int, height: int) -> np.ndarray:
        """perspective_view(…, interpolated=True), in one of the sampler's two frames."""
        check_panorama(pano)
        return self.sample(pano, *self.coords(pano.shape, yaw_deg, pitch_deg, hfov_deg,
                                              width, height))

    def sample(self, pano: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """`pano` at (u, v) (coords'), in one of the sampler's two frames."""
        shape = u.shape + pano.shape[2:]
        if not self._frames or self._frames[0].shape != shape \
                or self._frames[0].dtype != pano.dtype:
            self._frames = [np.empty(shape, pano.dtype) for _ in range(2)]
        self._frames.reverse()
        return _sampled(pano, u, v, self._frames[0])


def opaque_bgra(image: np.ndarray) -> np.ndarray:
    """An 8-bit BGR (or grey) panorama as opaque BGRA, what the viewer samples: OpenCV's
    remap has a vector path for four 8-bit channels and none for three (about twice as
    fast here), and Qt shows the frames without converting them. Others are returned as
    they are."""
    if image.dtype != np.uint8 or (image.ndim == 3 and image.shape[2] not in (1, 3)):
        return image
    code = cv2.COLOR_BGR2BGRA if image.ndim == 3 and image.shape[2] == 3 else cv2.COLOR_GRAY2BGRA
    return cv2.cvtColor(image, code)


def perspective_view(pano: np.ndarray, yaw_deg: float, pitch_deg: float, hfov_deg: float,
                     width: int, height: int, interpolated: bool = False) -> np.ndarray:
    """A width×height pinhole view looking at (yaw, pitch) with horizontal FOV `hfov_deg`
    (`interpolated`: see perspective_coords)."""
    check_panorama(pano)
    u, v = perspective_coords(pano.shape, yaw_deg, pitch_deg, hfov_deg, width, height,
                              interpolated)
    return _sampled(pano, u, v)


def _sampled(pano: np.ndarray, u: np.ndarray, v: np.ndarray, out=None) -> np.ndarray:
    """`pano` at (u, v), bilinear (into `out` when given). Longitude wraps through
    BORDER_WRAP; v is clamped, so rows never wrap pole to pole."""
    frame = cv2.remap(pano, u, v, cv2.INTER_LINEAR, dst=out, borderMode=cv2.BORDER_WRAP)
    if pano.ndim == 3 and frame.ndim == 2:
        frame = frame[:, :, None]
    return frame
