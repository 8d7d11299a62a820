"""Depth for a whole world: every scene without depth estimated by a model, each made to
agree with the depth its neighbours already have.

A monocular model gives each panorama's depth up to an unknown scale and shift in its
disparity space; the 12-view pipeline (restoration.depth_model) fixes the scale by the
floor alone, so two neighbours estimated separately disagree where they see the same wall.
Here each estimate is aligned to the scenes near it that already have depth (given, carried,
or estimated earlier in the same run, nearest first): their depth is warped to the scene's
viewpoint, and a scale and shift of inverse distance, 1/r' = a/r + b, is fitted on the
pixels both see (robustly: the worst residuals are left out and the fit repeated), with the
floor's own inverse distance (sin(-pitch) / camera height, below 50° down) as a weaker
second witness; a fit that does not lower the disagreement is not applied. What disagreement remains (the median relative difference on the shared
pixels) is recorded in the scene's lineage, so `info` can show it.

Scenes are estimated in order of their distance to the nearest scene that has depth, so
every estimate has the best neighbours available when its turn comes.

Any scene's depth — given, estimated or carried by a spawn — can be checked the same way
(`measure`, `record`): each neighbour's depth warped to it, the median relative difference
on the pixels both see, the lower median of those over the neighbours; past
DISAGREEMENT_LIMIT the scene is flagged (`flagged`: `info`, the grid's cards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..geometry.equirect import row_pitches
from ..geometry.reprojection import WarpSettings
from ..restoration.depth_model import FLOOR_PITCH, DepthModel, estimate_depth
from ..restoration.restore import check_cancel
from ..world.model import ImageRef, Lineage, World, WorldError, bearing, nearest_first
from . import fusion

NEIGHBOURS = 4           # at most this many references per scene, nearest first
MIN_SHARED = 0.02        # of the pixels: fewer shared ones make no fit (floor alone)
FLOOR_WEIGHT = 0.25      # the floor witness counts a quarter of the shared pixels
SAMPLES = 40_000         # pixels drawn for the fit
TRIM = 0.2               # the worst fifth of the residuals are left out of the refit
CHECK_WIDTH = 512        # a scene's agreement is measured at this width at most
# A scene whose depth is off its neighbours' by more than this (`measure`) is flagged. The demo
# world grown two rings through exact depth: 0.27-0.40 %; estimates aligned to neighbours
# (bench_world_depth): up to 7.6 %; unaligned ones 20-25 %; a depth scaled 10 % wrong: 9.6 %.
DISAGREEMENT_LIMIT = 0.10


@dataclass
class SceneDepth:
    """One scene's estimate: its depth, aligned, and how well it agrees."""

    id: str
    depth: np.ndarray
    references: list[str] = field(default_factory=list)
    scale: float = 1.0
    shift: float = 0.0
    before: float | None = None   # median relative disagreement, floor scale only
    after: float | None = None    # after the alignment

    def check(self) -> dict:
        """What the lineage records (`depth_check`)."""
        return {"references": list(self.references), "scale": round(self.scale, 5),
                "shift": round(self.shift, 6),
                "disagreement_before": None if self.before is None else round(self.before, 5),
                "disagreement": None if self.after is None else round(self.after, 5)}


def plan(world: World, scene_ids: list[str] | None = None, replace_depth: bool = False
         ) -> list[str]:
    """Which scenes to estimate, in order: `scene_ids` (or every scene without depth; with
    `replace_depth`, every estimated one too), nearest to a scene with depth first."""
    if scene_ids is not None:
        for sid in scene_ids:
            world.scene(sid)   # an unknown id is a WorldError naming it
        wanted = list(dict.fromkeys(scene_ids))
    else:
        wanted = [s.id for s in world.scenes.values()
                  if s.depth is None or (replace_depth and s.depth_origin == "estimated")]
    wanted = [sid for sid in wanted if world.scene(sid).panorama is not None]
    for sid in wanted if scene_ids is not None else ():
        scene = world.scene(sid)
        if scene.depth is not None and scene.depth_origin != "estimated":
            raise WorldError(f"scene {sid!r} has {scene.depth_origin or 'given'} depth; "
                             "only estimated depth is estimated again")
        if scene.depth is not None and not replace_depth:
            raise WorldError(f"scene {sid!r} already has estimated depth; replace it to "
                             "estimate it again")
    known = [s for s in world.scenes.values() if s.depth is not None and s.id not in wanted]
    order: list[str] = []
    left = [world.scene(sid) for sid in wanted]
    # Each scene's distance to the nearest known one, lowered as scenes become known
    # (not searched again over every known scene for every scene at every turn).
    gap = {s.id: min((bearing(k.position, s.position)[1] for k in known), default=math.inf)
           for s in left}
    while left:
        if known:
            nxt = min(left, key=lambda s: (gap[s.id], s.id))
        else:   # nothing has depth yet: start from the start scene (or the first)
            nxt = next((s for s in left if s.id == world.start), left[0])
        order.append(nxt.id)
        known.append(nxt)
        left.remove(nxt)
        for s in left:
            gap[s.id] = min(gap[s.id], bearing(nxt.position, s.position)[1])
    return order


def estimate_world(world: World, model: DepthModel, scene_ids: list[str],
                   camera_height: float, progress=None, cancel=None) -> list[SceneDepth]:
    """Each scene of `scene_ids` (in that order) estimated and aligned; nothing in `world`
    changes (`apply` does that)."""
    done: dict[str, np.ndarray] = {}
    out = []
    for n, sid in enumerate(scene_ids):
        check_cancel(cancel)
        scene = world.scene(sid)
        assert scene.panorama is not None   # plan() keeps only scenes with one

        def view_progress(k, total, n=n):
            if progress:
                progress(n * total + k, len(scene_ids) * total)

        raw = estimate_depth(model, scene.panorama.get(), camera_height, view_progress, cancel)
        result = align(world, sid, raw, camera_height, done, cancel)
        done[sid] = result.depth
        out.append(result)
    return out


def apply(world: World, results: list[SceneDepth], model_name: str) -> None:
    for r in results:
        world.update_scene(r.id, depth=ImageRef(r.depth), depth_origin="estimated",
                           lineage=with_check(world.scene(r.id).lineage, r, model_name))


def with_check(lineage: Lineage, result: SceneDepth, model_name: str) -> Lineage:
    """`lineage` recording how `result` was estimated and aligned."""
    return replace(lineage, depth_check={"model": model_name, **result.check()})


def align(world: World, sid: str, raw: np.ndarray, camera_height: float,
          estimated: dict[str, np.ndarray] | None = None, cancel=None) -> SceneDepth:
    """`raw` (scene `sid`'s estimate) fitted to its neighbours' depth (the world's, or
    `estimated` this run) and to the floor."""
    seen_by = neighbour_depths(world, sid, raw.shape, estimated, cancel)
    target, weight = _witnesses(raw, seen_by)
    floor_target, floor_mask = _floor(raw.shape, camera_height)
    result = SceneDepth(sid, raw, [rid for rid, _ in seen_by])
    if weight.mean() < MIN_SHARED:
        return result   # no neighbour sees enough of it: the floor's scale stands
    result.before = disagreement(raw, target, weight > 0)
    a, b = _fit(raw, target, weight, floor_target, floor_mask)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = a / raw + b
        aligned = np.where(np.isfinite(raw) & (inverse > 0), 1.0 / inverse, np.inf)
    after = disagreement(aligned, target, weight > 0)
    if after is None or result.before is None or after >= result.before:
        result.after = result.before   # no better than the floor's scale: keep the estimate
        return result
    result.depth, result.scale, result.shift = aligned.astype(np.float32), a, b
    result.after = after
    return result


def neighbour_depths(world: World, sid: str, shape,
                     estimated: dict[str, np.ndarray] | None = None, cancel=None,
                     width: int | None = None) -> list[tuple[str, np.ndarray]]:
    """(id, depth) of up to NEIGHBOURS scenes near `sid` with depth (the world's, or
    `estimated` this run), nearest first, each warped to `sid`'s viewpoint at `shape`
    (from sources shrunk to `width` first, if given: a warp costs its source's size)."""
    estimated = estimated or {}
    scene = world.scene(sid)
    views = []
    for ref in world.scenes.values():
        if ref.id == sid or ref.panorama is None or (ref.id not in estimated
                                                     and ref.depth is None):
            continue
        depth = estimated.get(ref.id)
        views.append(fusion.SourceView(ref.id, ref.position, ref.panorama,
                                       ImageRef(depth) if depth is not None else ref.depth))
    return warped_depths(views, scene.position, shape, cancel, width)


def warped_depths(views, position, shape, cancel=None,
                  width: int | None = None) -> list[tuple[str, np.ndarray]]:
    """(id, depth) of the NEIGHBOURS nearest of `views` (source views with depth) within
    fusion's reach of `position`, each warped there at `shape` (shrunk to `width` first)."""
    refs = [v for d, v in nearest_first(views, position) if d < fusion.MAX_DISTANCE]
    seen_by: list[tuple[str, np.ndarray]] = []
    for source in refs[:NEIGHBOURS]:
        check_cancel(cancel)
        if width is not None:
            source = fusion.shrunk(source, width)
        warped = fusion.reproject(source, position, shape, WarpSettings("depth"))
        if warped.depth is not None:
            seen_by.append((source.id, warped.depth))
    return seen_by


def _witnesses(raw: np.ndarray, seen_by) -> tuple[np.ndarray, np.ndarray]:
    """The references' depth at each pixel (the nearest reference's where several see
    it) and a weight (0 where none does, or where either side is sky)."""
    target = np.full(raw.shape, np.nan, np.float32)
    for _, depth in seen_by:
        fill = np.isnan(target) & np.isfinite(depth) & (depth > 0)
        target[fill] = depth[fill]
    weight = (np.isfinite(target) & np.isfinite(raw) & (raw > 0)).astype(np.float32)
    return target, weight


def _floor(shape, camera_height: float) -> tuple[np.ndarray, np.ndarray]:
    pitch = np.broadcast_to(row_pitches(shape[0])[:, None], shape)
    mask = pitch < FLOOR_PITCH
    inverse = np.where(mask, np.sin(np.radians(-pitch)) / camera_height, np.nan)
    return inverse.astype(np.float32), mask


def _fit(raw, target, weight, floor_target, floor_mask) -> tuple[float, float]:
    """(a, b) of 1/r' = a/r + b, least squares on sampled shared pixels, refitted without
    the worst TRIM of them; the floor pixels (where the estimate is not sky) join with
    FLOOR_WEIGHT of the shared pixels' total weight. a stays positive."""
    rng = np.random.default_rng(0)
    shared = np.flatnonzero(weight.ravel() > 0)
    floor = np.flatnonzero((floor_mask & np.isfinite(raw)).ravel())
    shared = rng.choice(shared, min(SAMPLES, len(shared)), replace=False)
    floor = rng.choice(floor, min(SAMPLES // 4, len(floor)), replace=False) if len(floor) \
        else floor
    x = np.concatenate([1.0 / raw.ravel()[shared], 1.0 / raw.ravel()[floor]]).astype(np.float64)
    y = np.concatenate([1.0 / target.ravel()[shared], floor_target.ravel()[floor]])
    w = np.concatenate([np.ones(len(shared)),
                        np.full(len(floor), FLOOR_WEIGHT * len(shared) / max(1, len(floor)))])
    keep = np.isfinite(x) & np.isfinite(y)
    x, y, w = x[keep], y[keep], w[keep]
    a, b = 1.0, 0.0
    for _ in range(2):
        sw = np.sqrt(w)
        (a, b), *_ = np.linalg.lstsq(np.stack([x, np.ones_like(x)], 1) * sw[:, None], y * sw,
                                      rcond=None)
        if not (math.isfinite(a) and a > 0):
            return 1.0, 0.0
        residual = np.abs(a * x + b - y) / np.maximum(y, 1e-6)
        limit = np.quantile(residual, 1 - TRIM)
        w = np.where(residual <= limit, w, 0.0)
    return float(a), float(b)


def measure(world: World, sid: str, cancel=None) -> dict:
    """How well scene `sid`'s own depth (given, estimated or carried) agrees with its
    neighbours' on the pixels both see, at CHECK_WIDTH: {"references": the neighbours that
    see enough of it, "disagreement": the lower median over them of each one's median
    relative difference (of two, the smaller: one wrong neighbour does not make the scenes
    around it look wrong), None without any}."""
    depth = world.scene(sid).depth
    if depth is None:
        raise WorldError(f"scene {sid!r} has no depth to check")
    own = fusion.smaller(depth, CHECK_WIDTH, nearest=True)
    assert own is not None
    return _agreement(own, neighbour_depths(world, sid, own.shape, cancel=cancel,
                                            width=CHECK_WIDTH))


def measure_views(depth: np.ndarray, position, views, cancel=None) -> dict:
    """`measure` of a depth map at `position` against source views (a grow's worker has
    its spawn's sources, not the world)."""
    own = fusion.smaller(ImageRef(depth), CHECK_WIDTH, nearest=True)
    assert own is not None
    return _agreement(own, warped_depths([v for v in views if v.depth is not None], position,
                                         own.shape, cancel, CHECK_WIDTH))


def _agreement(own: np.ndarray, seen_by) -> dict:
    found = {}
    for rid, seen in seen_by:
        target, weight = _witnesses(own, [(rid, seen)])
        value = disagreement(own, target, weight > 0) if weight.mean() >= MIN_SHARED else None
        if value is not None:
            found[rid] = value
    values = sorted(found.values())
    return {"references": list(found),
            "disagreement": values[(len(values) - 1) // 2] if values else None}


def checked(lineage: Lineage, measured: dict) -> Lineage:
    """`lineage` with a new measurement (`measure`) in its depth check; how an estimate
    was made (model, scale, shift, the disagreement before alignment) stays."""
    return replace(lineage, depth_check={**lineage.depth_check, **measured})


def measure_new(world: World, scenes, cancel=None, progress=None) -> dict[str, dict]:
    """Scenes not yet in `world` (a snapshot: it is not changed) checked as if added, in
    order (`measure`): id → check, for those with depth; `progress(done, total)`."""
    copy = world.copy_structure()
    for scene in scenes:
        copy.add_scene(scene)
    with_depth = [s for s in scenes if s.depth is not None]
    measured = {}
    for k, scene in enumerate(with_depth):
        measured[scene.id] = measure(copy, scene.id, cancel)
        if progress:
            progress(k + 1, len(with_depth))
    return measured


def record(world: World, sid: str, cancel=None) -> dict:
    """Measure scene `sid`'s agreement (`measure`) and keep it in its lineage."""
    measured = measure(world, sid, cancel)
    world.update_scene(sid, lineage=checked(world.scene(sid).lineage, measured))
    return measured


def flagged(check: dict | None) -> float | None:
    """The disagreement of a depth check when it exceeds DISAGREEMENT_LIMIT, else None."""
    value = (check or {}).get("disagreement")
    return value if value is not None and value > DISAGREEMENT_LIMIT else None


def disagreement(depth: np.ndarray, target: np.ndarray, where: np.ndarray) -> float | None:
    """Median |depth − target| / target where both are finite numbers."""
    ok = where & np.isfinite(depth) & np.isfinite(target) & (target > 0)
    if not ok.any():
        return None
    return float(np.median(np.abs(depth[ok] - target[ok]) / target[ok]))
