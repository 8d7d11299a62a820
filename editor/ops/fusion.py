"""Fusion: a new viewpoint made from every scene that saw it (pure numpy/OpenCV, no Qt).

Each source scene is reprojected to the new viewpoint with its best geometry — its depth
mesh where it has one, its proxy otherwise (`editor.geometry.reprojection`) — and the reprojections
are fused per pixel by confidence:

- a hole (no surface of that source reaches the pixel) has none;
- the least magnified wins: confidence grows with the stretch (1 = as sharp as the
  source, capped there: a squeezed patch is no better than a sharp one);
- nearer viewpoints win ties (less of the world changed between them);
- among depth sources the nearest surface wins: a source that sees farther than another
  looks past something the other shows is there (opaque surfaces);
- a proxy's guess of the geometry counts only where no depth source sees.

Weights are sharpened so that one source dominates where it is clearly better and
feathered so the hand-over is not a seam. Where the sources disagree in colour after
warping (more than AGREE grey levels apart: a proxy put a wall, a tree or a pillar in
another place for each of them), no blend is made at all — a blend there is a ghost, two
translucent copies — but one source is chosen per region: the most confident (nearest,
least magnified, depth before a proxy), its label map cleaned of specks, with a
narrow feather where regions meet; where they agree, the weighted blend stands.
What no source saw becomes the fused hole mask; the fused stretch says how well the
rest was seen, so restoration heals only that.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..base.errors import WorldError
from ..world.model import ImageRef, Scene, World, bearing, named, nearest_first
from ..geometry.reprojection import Warped, WarpSettings, heal_holes, reproject_panorama

NEAR_STEPS = 2.0        # `--sources near`: scenes within two steps of the new viewpoint
MAX_SOURCES = 6         # beyond this many the farthest add little and cost a warp each
MAX_DISTANCE = 0.95     # the warps move less than the unit sphere's radius
PROXY_WEIGHT = 1e-3     # a proxy source fills in only where no depth source sees
DEPTH_TOLERANCE = 0.05  # a surface within 5 % of the nearest one is the same surface
SHARPNESS = 4.0         # confidence ** SHARPNESS: the clearly better source dominates
PARENT_BONUS = 1.25     # ties go to the parent (the first view): its step is the user's
FEATHER = 2.0           # σ in pixels of the weights' hand-over between sources
AGREE = 24              # grey levels: sources closer than this agree (blended), else chosen
CHOICE_FEATHER = 1.0    # σ of the hand-over between chosen regions (narrow: no ghost)
CHOICE_PARENT_BONUS = 2.0   # where they disagree, another source must be twice as confident
CHOICE_WIDTH = 1024     # the choice is made at this width at most, then brought back up
SPECK = 7               # the chosen-source map is median filtered over SPECK × SPECK
SOURCE_MODES = ("near", "parent")


@dataclass(frozen=True)
class SourceView:
    """A scene as a source for a new viewpoint: where it stands and its pixels."""

    id: str
    position: tuple[float, float]
    panorama: ImageRef
    depth: ImageRef | None = None


@dataclass(frozen=True)
class Reprojection:
    """One source seen from the new viewpoint."""

    id: str
    geometry: str            # depth, floor or sphere
    distance: float          # from the source's viewpoint to the new one
    image: np.ndarray
    stretch: np.ndarray
    holes: np.ndarray        # bool
    depth: np.ndarray | None  # distance from the new viewpoint (NaN in holes), depth only


@dataclass(frozen=True)
class Fused:
    image: np.ndarray        # holes inpainted
    stretch: np.ndarray
    holes: np.ndarray        # no source saw these pixels
    depth: np.ndarray | None  # holes completed; None when no source had depth
    shares: tuple[tuple[str, str, float], ...]  # (id, geometry, share of the pixels)
    source_map: np.ndarray | None = None  # uint8: k ≥ 1 the source k − 1 chiefly used, 0 holes


def source_view(scene: Scene) -> SourceView:
    if scene.panorama is None:
        raise WorldError(f"{named(scene)} has no panorama")
    return SourceView(scene.id, scene.position, scene.panorama, scene.depth)


def sources_near(world: World, position, parent: str, reach: float,
                 exclude: tuple[str, ...] = (), with_depth: bool = True) -> list[SourceView]:
    """The scenes other than the parent (and `exclude`) with a panorama, as `nearest`
    picks them."""
    return nearest([source_view(s) for s in world.scenes.values()
                    if s.id not in exclude and s.id != parent and s.panorama is not None],
                   position, reach, with_depth)


def nearest(views, position, reach: float, with_depth: bool = True) -> list[SourceView]:
    """Of `views`, those within `reach` of `position` (and of the warps' range), nearest
    first (ties by id), at most MAX_SOURCES − 1 (the parent is the first source);
    `with_depth=False` drops their depth (the user asked for a proxy)."""
    reach = min(reach, MAX_DISTANCE)
    chosen = [v for d, v in nearest_first(views, position) if d <= reach][:MAX_SOURCES - 1]
    return chosen if with_depth else [without_depth(v) for v in chosen]


def without_depth(view: SourceView) -> SourceView:
    return SourceView(view.id, view.position, view.panorama)


def shrunk(view: SourceView, width: int) -> SourceView:
    """`view` with its panorama (area-averaged) and depth (nearest: no surface is blended
    with the sky or another behind it) at `width` at most (a preview, a depth check)."""
    depth = smaller(view.depth, width, nearest=True)
    return SourceView(view.id, view.position, ImageRef(smaller(view.panorama, width)),
                      ImageRef(depth) if depth is not None else None)


def smaller(ref: ImageRef | None, width: int, nearest: bool = False) -> np.ndarray | None:
    """`ref`'s pixels at `width` at most (`nearest`: no blending, for a depth)."""
    if ref is None:
        return None
    image = ref.get()
    if image.shape[1] <= width:
        return image
    return cv2.resize(image, (width, width // 2), interpolation=cv2.INTER_NEAREST
                      if nearest else cv2.INTER_AREA)


def reproject(source: SourceView, position, shape, geometry: WarpSettings,
              parent: bool = False) -> Reprojection:
    """`source` seen from `position` at the output `shape` (H, W), through what `geometry`
    gives it (`WarpSettings.through`: its depth, else a proxy)."""
    yaw, distance = bearing(source.position, position)
    kind = geometry.through(source.depth is not None, parent)
    depth = source.depth.get() if kind == "depth" and source.depth is not None else None
    w = reproject_panorama(source.panorama.get(), yaw, distance, kind, geometry.camera_height,
                           depth)
    return _resized(Reprojection(source.id, w.geometry, distance, w.image, w.stretch, w.holes,
                                 w.depth), shape)


def _resized(r: Reprojection, shape) -> Reprojection:
    h, w = shape[:2]
    if r.image.shape[:2] == (h, w):
        return r
    nearest = cv2.INTER_NEAREST
    return Reprojection(
        r.id, r.geometry, r.distance,
        cv2.resize(r.image, (w, h), interpolation=cv2.INTER_AREA
                   if r.image.shape[1] > w else cv2.INTER_LINEAR),
        cv2.resize(r.stretch, (w, h), interpolation=nearest),
        cv2.resize(r.holes.astype(np.uint8), (w, h), interpolation=nearest) > 0,
        None if r.depth is None else cv2.resize(r.depth, (w, h), interpolation=nearest))


def confidence(views: list[Reprojection]) -> np.ndarray:
    """K×H×W weights (not normalised; 0 where a source does not count); views[0] is
    the parent."""
    layers = []
    for k, r in enumerate(views):
        detail = np.clip(r.stretch, 1e-3, 1.0)
        w = (detail * (1.0 / (0.05 + r.distance)) * (PARENT_BONUS if k == 0 else 1.0)) \
            ** SHARPNESS
        if r.geometry != "depth":
            w = w * PROXY_WEIGHT
        layers.append(np.where(r.holes, 0.0, w).astype(np.float32))
    weights = np.stack(layers)
    nearest = _nearest_surface(views)
    if nearest is not None:
        for k, r in enumerate(views):
            if r.depth is not None:
                with np.errstate(invalid="ignore"):
                    behind = r.depth > nearest * (1 + DEPTH_TOLERANCE)
                weights[k][behind] = 0.0
    return weights


def _nearest_surface(views: list[Reprojection]) -> np.ndarray | None:
    depths = [np.where(r.holes, np.inf, r.depth) for r in views if r.depth is not None]
    return np.min(depths, axis=0) if depths else None


def _feathered(weights: np.ndarray) -> np.ndarray:
    """Weights blurred a little where a source may count, zero where it may not."""
    out = np.empty_like(weights)
    for k, w in enumerate(weights):
        out[k] = np.where(w > 0, cv2.GaussianBlur(w, (0, 0), FEATHER), 0.0)
    return out


def fuse(views: list[Reprojection], hole_stretch: float) -> Fused:
    """Fuse reprojections of one viewpoint (see the module docstring)."""
    weights = _feathered(confidence(views))
    total = weights.sum(axis=0)
    holes = total <= 0
    norm = np.where(holes, 0.0, weights / np.where(holes, 1.0, total)).astype(np.float32)
    norm = chosen_where_disagreeing(views, norm, holes)
    image = sum(n[..., None] * r.image.astype(np.float32) if r.image.ndim == 3
                else n * r.image.astype(np.float32) for n, r in zip(norm, views))
    dtype = views[0].image.dtype
    if dtype.kind in "ui":
        image = np.clip(np.rint(image), 0, np.iinfo(dtype).max)
    image = np.asarray(image).astype(dtype)
    stretch = np.asarray(sum(n * r.stretch for n, r in zip(norm, views)), np.float32)
    healed = heal_holes(Warped(image, _fused_depth(views, norm, holes), holes, "fused",
                               lambda: stretch), hole_stretch)
    pixels = norm[0].size
    shares = tuple((r.id, r.geometry, round(float(n.sum()) / pixels, 4))
                   for n, r in zip(norm, views))
    source_map = np.where(holes, 0, np.argmax(norm, axis=0) + 1).astype(np.uint8)
    return Fused(healed.image, healed.stretch, holes, healed.depth, shares, source_map)


def _luma(image: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 and \
        image.shape[2] >= 3 else (image[..., 0] if image.ndim == 3 else image)
    scale = 255.0 / np.iinfo(grey.dtype).max if grey.dtype.kind in "ui" else 255.0
    return cv2.GaussianBlur(grey.astype(np.float32) * np.float32(scale), (0, 0), 1.0)


def chosen_where_disagreeing(views: list[Reprojection], norm: np.ndarray,
                             holes: np.ndarray) -> np.ndarray:
    """The normalised weights `norm` (K×H×W), replaced where the sources disagree in colour
    by one source per region (the most confident): see the module docstring. Decided at
    CHOICE_WIDTH at most (a region, not a pixel, is what is chosen) and brought back up."""
    if len(views) < 2:
        return norm
    full = norm.shape[1:]
    small = _choice_size(full)
    lumas = np.stack([_luma(_sized(r.image, small, cv2.INTER_AREA)) for r in views])
    low = np.stack([_sized(n, small, cv2.INTER_AREA) for n in norm])
    valid = low > 1e-3
    # The parent is the user's step: another source replaces it only where it is clearly
    # the better witness (a proxy's disagreement says one of them is wrong, not which).
    bonus = np.ones((len(views), 1, 1), np.float32)
    bonus[0] = CHOICE_PARENT_BONUS
    best = np.argmax(low * bonus, axis=0)
    best_luma = np.take_along_axis(lumas, best[None], 0)[0]
    spread = np.max(np.where(valid, np.abs(lumas - best_luma), 0.0), axis=0)
    disagree = (spread > AGREE) & ~_sized(holes.astype(np.uint8), small, cv2.INTER_NEAREST) \
        .astype(bool)
    if not disagree.any():
        return norm
    labels = cv2.medianBlur(best.astype(np.uint8), SPECK).astype(np.int64)   # no specks
    labels = np.where(np.take_along_axis(valid, labels[None], 0)[0], labels, best)
    alpha = np.clip(cv2.GaussianBlur(disagree.astype(np.float32), (0, 0), 1.5) * 2, 0, 1)
    alpha = _sized(np.maximum(alpha, disagree), full, cv2.INTER_LINEAR)
    chosen = np.stack([np.where(norm[k] > 0, _sized(cv2.GaussianBlur(
        (labels == k).astype(np.float32), (0, 0), CHOICE_FEATHER), full, cv2.INTER_LINEAR),
        0.0) for k in range(len(views))])
    total = chosen.sum(axis=0)
    chosen = np.where(total > 0, chosen / np.where(total > 0, total, 1.0), norm)
    return ((1 - alpha) * norm + alpha * chosen).astype(np.float32)


def _choice_size(shape) -> tuple[int, int]:
    h, w = shape
    if w <= CHOICE_WIDTH:
        return h, w
    return max(1, round(h * CHOICE_WIDTH / w)), CHOICE_WIDTH


def _sized(a: np.ndarray, size: tuple[int, int], interpolation) -> np.ndarray:
    if a.shape[:2] == size:
        return a
    return cv2.resize(a, (size[1], size[0]), interpolation=interpolation)


def _fused_depth(views, norm, holes) -> np.ndarray | None:
    """The depth sources' weighted depth (the nearest surface's, by `confidence`), NaN where
    only proxies or nobody saw (`heal_holes` completes it there from the far side)."""
    parts = [(n, r.depth) for n, r in zip(norm, views) if r.depth is not None]
    if not parts:
        return None
    weight = sum(n for n, _ in parts)
    sky = np.zeros(holes.shape, bool)
    total = np.zeros(holes.shape, np.float32)
    for n, d in parts:
        counted = n > 0
        sky |= counted & np.isinf(d)
        total += np.where(counted & np.isfinite(d), n * np.nan_to_num(d, posinf=0.0), 0.0)
    seen = weight > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = np.where(sky, np.inf, total / np.where(seen, weight, 1.0)).astype(np.float32)
    depth[~seen] = np.nan
    return depth


def reach_for(step: float) -> float:
    return min(NEAR_STEPS * step, MAX_DISTANCE)


def describe(shares) -> str:
    """"s1 61 %, s3 32 %": the sources and their shares, for people."""
    return ", ".join(f"{sid} {abs(100 * share):.0f} %" for sid, _, share in shares)

