"""Depth from a monocular depth model (ONNX, a user's file) for a whole panorama (no Qt).

Contracts, read from the session's own names and shapes:
- the Hugging Face export (Depth Anything V2 and others): `pixel_values` [1,3,H,W] →
  `predicted_depth` [1,H,W];
- the other common one: `image` [1,3,H,W] → `depth` [1,1,H,W] or [1,H,W].
Input RGB/255 normalised with ImageNet mean/std; a static input size is used as it is, a
dynamic one gets 518² (a multiple of 14, as these ViT models want). Output: relative
disparity of planar depth, with an unknown scale and shift per image.

A panorama is seen as 12 perspective views (the vertices of an icosahedron, 100° wide, so
neighbours overlap). Each view's disparity becomes inverse ray distance (planar depth over
the cosine off the view's axis); the views' unknown scales and shifts are fitted to agree
where they overlap (least squares, the first view fixed), then blended with weights that
fall to zero at each view's border, so there is no seam at tile borders, at the
wrap-around or at the poles. Disparity ≈ 0 is sky (inf). The metric scale comes from the
floor: below 50° down the ground plane is assumed at the camera height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .equirect import column_yaws, directions, row_pitches
from .perspective import perspective_view
from .restore import RestoreError, check_cancel

CONTRACTS = {"pixel_values": "predicted_depth", "image": "depth"}
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)
DEFAULT_SIZE = 518
VIEW_FOV = 100.0
FLOOR_PITCH = -50.0   # below this, the floor (for the metric scale)
SKY = 1e-3            # inverse distance below this fraction of the median: infinity


class DepthModelError(RestoreError):
    """A depth model that does not fit a known contract; names what was found."""


@dataclass
class DepthModel:
    path: Path
    session: object
    input_name: str
    output_name: str
    size: tuple[int, int]   # (height, width) fed to the model
    provider: str

    def describe(self) -> str:
        return (f"{self.path.name}: {self.input_name} [1,3,{self.size[0]},{self.size[1]}] → "
                f"{self.output_name}, on {self.provider.replace('ExecutionProvider', '')}")

    def disparity(self, rgb_view: np.ndarray) -> np.ndarray:
        """The model's relative disparity for a BGR view, at the view's size."""
        h, w = self.size
        x = cv2.resize(rgb_view, (w, h), interpolation=cv2.INTER_AREA)[:, :, ::-1]
        x = ((x.astype(np.float32) / 255.0 - MEAN) / STD).transpose(2, 0, 1)[None]
        out = np.asarray(self.session.run([self.output_name],  # type: ignore[attr-defined]
                                          {self.input_name: np.ascontiguousarray(x)})[0])
        out = out.reshape(out.shape[-2], out.shape[-1]).astype(np.float32)
        return cv2.resize(out, (rgb_view.shape[1], rgb_view.shape[0]),
                          interpolation=cv2.INTER_LINEAR)


def load_depth_model(path) -> DepthModel:
    """An onnxruntime session on a depth model, checked against the contracts."""
    from .restore_onnx import ModelContractError, make_session
    path = Path(path)
    try:
        session = make_session(path)
    except ModelContractError as exc:
        raise DepthModelError(str(exc)) from None
    ins, outs = session.get_inputs(), session.get_outputs()
    found = (f"inputs {[(i.name, i.shape) for i in ins]}, outputs "
             f"{[(o.name, o.shape) for o in outs]}")
    expected = "pixel_values [1,3,H,W] → predicted_depth, or image [1,3,H,W] → depth"
    by_name = {i.name: i for i in ins}
    names = [n for n in CONTRACTS if n in by_name]
    if len(ins) != 1 or not names or CONTRACTS[names[0]] not in {o.name for o in outs}:
        raise DepthModelError(f"{path}: not a depth model Unroll knows: found {found}; "
                              f"expected {expected}")
    shape = list(by_name[names[0]].shape)
    out_rank = len(next(o for o in outs if o.name == CONTRACTS[names[0]]).shape)
    if len(shape) != 4 or shape[1] not in (3, "3") and isinstance(shape[1], int) \
            or out_rank not in (3, 4):
        raise DepthModelError(f"{path}: found {found}; expected {expected}")
    size = tuple(d if isinstance(d, int) and d > 0 else DEFAULT_SIZE for d in shape[2:])
    return DepthModel(path, session, names[0], CONTRACTS[names[0]], (size[0], size[1]),
                      session.get_providers()[0])


def icosahedron_views() -> list[tuple[float, float]]:
    """(yaw, pitch) in degrees of the 12 vertices of an icosahedron."""
    phi = (1 + math.sqrt(5)) / 2
    verts: list[tuple[float, float, float]] = []
    for s1 in (-1.0, 1.0):
        for s2 in (-1.0, 1.0):
            verts += [(0.0, s1, s2 * phi), (s1, s2 * phi, 0.0), (s2 * phi, 0.0, s1)]
    out = []
    for x, y, z in verts:
        n = math.sqrt(x * x + y * y + z * z)
        out.append((math.degrees(math.atan2(y, x)), math.degrees(math.asin(z / n))))
    return out


def _view_basis(yaw: float, pitch: float):
    y, p = math.radians(yaw), math.radians(pitch)
    fwd = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    right = np.array([-math.sin(y), math.cos(y), 0.0])
    up = np.array([-math.sin(p) * math.cos(y), -math.sin(p) * math.sin(y), math.cos(p)])
    return fwd, right, up


def _in_view(dirs: np.ndarray, yaw: float, pitch: float, size: int):
    """For panorama directions: (x, y) pixel coordinates in a view, cos off its axis, and a
    blending weight that falls to 0 at the view's border (0 outside it)."""
    fwd, right, up = _view_basis(yaw, pitch)
    z = dirs @ fwd
    focal = (size / 2) / math.tan(math.radians(VIEW_FOV) / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        xn = np.where(z > 1e-6, (dirs @ right) / z, np.inf) * focal / (size / 2)
        yn = np.where(z > 1e-6, (dirs @ up) / z, np.inf) * focal / (size / 2)
    edge = np.maximum(np.abs(xn), np.abs(yn))
    weight = np.clip(1 - edge, 0, 1) ** 2
    seen = weight > 0  # elsewhere the coordinates are meaningless (behind, or inf)
    x = np.where(seen, (xn + 1) * size / 2 - 0.5, 0)
    y = np.where(seen, (1 - yn) * size / 2 - 0.5, 0)
    return x.astype(np.float32), y.astype(np.float32), z, weight


def estimate_depth(model: DepthModel, pano: np.ndarray, camera_height: float = 0.3,
                   progress=None, cancel=None, view_size: int = 512) -> np.ndarray:
    """Ray distance per panorama pixel (float32, inf sky), metric by the floor."""
    h, w = pano.shape[:2]
    views = icosahedron_views()
    dirs = directions(column_yaws(w)[None, :], row_pitches(h)[:, None])
    inv = []     # per view: inverse ray distance, up to its scale and shift
    for k, (yaw, pitch) in enumerate(views):
        check_cancel(cancel)
        tile = perspective_view(pano, yaw, pitch, VIEW_FOV, view_size, view_size)
        disparity = model.disparity(tile)
        x, y, z, weight = _in_view(dirs, yaw, pitch, view_size)
        sampled = cv2.remap(disparity, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        inv.append((sampled, np.clip(z, 0, 1), weight))
        if progress:
            progress(k + 1, len(views) + 1)
    scale, shift = _align(inv)
    num = np.zeros((h, w))
    den = np.zeros((h, w))
    for (d, z, wt), s, t in zip(inv, scale, shift):
        num += wt * z * (s * d + t)   # planar disparity × cos = inverse ray distance
        den += wt
    rho = num / np.maximum(den, 1e-12)
    median = np.median(rho[rho > 0]) if (rho > 0).any() else 1.0
    sky = rho <= SKY * median
    pitches = row_pitches(h)[:, None] * np.ones((1, w))
    floor = (pitches < FLOOR_PITCH) & ~sky
    if floor.any():  # on the floor, 1/r = sin(-pitch) / camera height
        metric = float(np.median(np.sin(np.radians(-pitches[floor])) / camera_height
                                 / rho[floor]))
    else:
        metric = 1.0
    with np.errstate(divide="ignore"):
        depth = np.where(sky, np.inf, 1.0 / (metric * np.maximum(rho, 1e-12)))
    if progress:
        progress(len(views) + 1, len(views) + 1)
    return depth.astype(np.float32)


def _align(inv, samples: int = 4000):
    """Per-view (scale, shift) making the views agree where they overlap (view 0 fixed)."""
    n = len(inv)
    h, w = inv[0][0].shape
    rng = np.random.default_rng(0)
    idx = rng.integers(0, h * w, samples)
    rows, rhs = [], []
    for i in range(n):
        for j in range(i + 1, n):
            wi, wj = inv[i][2].ravel()[idx], inv[j][2].ravel()[idx]
            both = (wi > 0.05) & (wj > 0.05)
            if both.sum() < 8:
                continue
            di, zi = inv[i][0].ravel()[idx][both], inv[i][1].ravel()[idx][both]
            dj, zj = inv[j][0].ravel()[idx][both], inv[j][1].ravel()[idx][both]
            weight = np.sqrt(np.minimum(wi[both], wj[both]))
            row = np.zeros((both.sum(), 2 * n))
            row[:, 2 * i], row[:, 2 * i + 1] = zi * di, zi
            row[:, 2 * j], row[:, 2 * j + 1] = -zj * dj, -zj
            rows.append(row * weight[:, None])
            rhs.append(np.zeros(both.sum()))
    a = np.concatenate(rows)
    b = np.concatenate(rhs)
    # View 0's scale is fixed at 1 (the floor sets the real one). Its shift is not: the
    # overlaps pin every shift down, since one direction lies at different angles off the
    # axes of the views that see it.
    b = b - a[:, 0]
    a = a[:, 1:]
    solution = np.linalg.lstsq(a, b, rcond=None)[0]
    scale = np.concatenate([[1.0], solution[1::2]])
    shift = solution[0::2]
    return scale, shift
