"""Spawning a scene: the operations both the CLI and the editor use (no Qt here).

- `check_spawn` validates what a user asked for (step, proxy, camera height);
- `prepare_spawn` turns a request into a `SpawnJob` against the world: the target place
  checked (a place that holds a scene is refused unless the request replaces it), the
  sources gathered (with `sources="near"`, every scene within two steps: `editor.ops.fusion`);
- `spawn_scene` (`SpawnJob.run`) is the worker half: a frozen request and the pixels in,
  a finished `SpawnResult` out; it touches no world;
- `place_spawn` is the owner's half: the new scene and the links it gets, built but not
  added (the CLI adds them with `apply_spawn`, the editor through an undo command);
  `replacement` the same for a new version of an existing scene.

Growing many at once is `editor.ops.grow`; starting a world, `editor.ops.worlds`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import fusion
from ..world import images
from .. import warp
from ..world.model import (ImageRef, Lineage, Scene, World, WorldError, bearing, named,
                           nearest_first, offset, scenes_around)
from ..world.spacing import grid_move, spacing_set_by
from ..geometry.holes import occluder_band
from ..geometry.reprojection import HOLE_STRETCH, WarpSettings, heal_holes
from ..restoration.restore import (RestoreError, RestoreSettings, check_cancel, get_restorer,
                                   lineage_settings, resolve_backend, settings_used)

@dataclass(frozen=True)
class SpawnRequest:
    parent: str
    yaw: float
    step: float
    proxy: str = "sphere"
    camera_height: float | None = None
    settings: RestoreSettings = field(default_factory=RestoreSettings)
    # None: the cardinal neighbour cell, if free and the step is the grid spacing
    cell: tuple[int, int] | None = None
    title: str | None = None
    sources: str = "parent"   # "near": fused from every scene within reach (fusion)
    replace: bool = False     # a place that holds a scene gets a new version of it
    # Other sources go through their depth, unless the user chose a proxy (sphere, floor).
    depth_sources: bool = True

    @classmethod
    def asked(cls, world: World, parent: Scene, yaw: float, step: float, proxy: str = "auto",
              camera_height: float | None = None, **fields) -> SpawnRequest:
        """The request for a spawn a user asked for from `parent`: its step and geometry
        checked and decided once (`check_spawn`)."""
        step, geometry = check_spawn(step, proxy, camera_height, world, parent)
        return cls(parent.id, yaw, step, geometry.proxy, geometry.camera_height,
                   depth_sources=geometry.depth_sources, **fields)

    @property
    def warp_settings(self) -> WarpSettings:
        return WarpSettings(self.proxy, self.camera_height, self.depth_sources)


@dataclass(frozen=True)
class SpawnResult:
    request: SpawnRequest
    panorama: np.ndarray
    distorted: np.ndarray
    stretch: np.ndarray
    backend: str
    seconds: float
    depth: np.ndarray | None = None   # carried from the parent (holes completed), if any
    holes: np.ndarray | None = None   # pixels no surface of the parent reached
    sources: tuple = ()               # fused: (id, geometry, share of the pixels) each
    replaces: str | None = None       # the scene this is a new version of
    recorded: dict = field(default_factory=dict)   # the lineage's settings (lineage_settings)
    source_map: np.ndarray | None = None   # fused: which source each pixel came from
    depth_check: dict = field(default_factory=dict)  # measured where it ran (a grow's worker)


def spawn_scene(parent_panorama: np.ndarray, request: SpawnRequest, progress=None,
                cancel=None, parent_depth: np.ndarray | None = None,
                others: tuple[fusion.SourceView, ...] = (),
                origin: tuple[float, float] = (0.0, 0.0)) -> SpawnResult:
    """Warp the parent's panorama to the new viewpoint and restore it. With the depth
    proxy, the parent's depth gives the geometry: disoccluded holes are healed
    (`heal_holes`: inpainted first, then restored by the backend as badly magnified) and
    the new scene carries the warped depth, its holes completed from their far side. With
    `others` (sources standing elsewhere; the parent stands at `origin`), every source is
    reprojected and they are fused (`editor.ops.fusion`) before restoration."""
    t0 = time.perf_counter()
    check_cancel(cancel)
    shares: tuple = ()
    holes: np.ndarray | None
    source_map: np.ndarray | None = None
    if others:
        depth = ImageRef(parent_depth) if parent_depth is not None else None
        parent = fusion.SourceView(request.parent, origin, ImageRef(parent_panorama), depth)
        fused = fuse_sources(parent, others, request, cancel)
        distorted, stretch, holes, carried = fused.image, fused.stretch, fused.holes, fused.depth
        shares, source_map = fused.shares, fused.source_map
        if not holes.any() and carried is None:
            holes = None
    else:
        if request.proxy == "depth" and parent_depth is None:
            raise warp.WarpParameterError(f"scene {request.parent!r} has no depth for the "
                                          "depth proxy")
        warped = request.warp_settings.reproject(parent_panorama, request.yaw, request.step,
                                                 parent_depth, parent=True)
        healed = heal_holes(warped)
        distorted, stretch, carried = healed.image, healed.stretch, healed.depth
        holes = healed.holes if healed.geometry == "depth" else None
    check_cancel(cancel)
    backend = resolve_backend(request.settings.backend)
    restorer = get_restorer(backend)

    def restore_progress(done, total):
        if progress:
            progress(1 + done, 1 + total)

    if progress:
        progress(1, 2)
    # A model repainting the holes (LaMa, diffusion) is handed their occluder's edge too,
    # so it cannot extend the occluder into them (the scene keeps the true holes).
    masked = holes
    if holes is not None and carried is not None and holes.any() and \
            _repaints_holes(backend, request.settings):
        masked = holes | occluder_band(holes, np.where(holes, np.nan, carried))
    restored = restorer.restore(distorted, stretch, request.settings, restore_progress, cancel,
                                holes=masked)
    # Recorded here, in the worker: the backend's notes may need its model loaded.
    return SpawnResult(request, restored, distorted, stretch, backend,
                       time.perf_counter() - t0, carried, holes, shares,
                       recorded=lineage_settings(backend, request.settings),
                       source_map=source_map)


def _repaints_holes(backend: str, settings: RestoreSettings) -> bool:
    """Whether the backend repaints holes from their surroundings (diffusion, or a LaMa
    model): the one its mask's occluder edge is for. The shipped restorer was trained on
    the holes alone; the classical one keeps the fill."""
    if backend == "diffusion":
        return True
    if backend != "learned" or not settings.model:
        return False
    from .. import restore_onnx
    try:
        return restore_onnx.load_model(settings.model).contract == restore_onnx.LAMA_CONTRACT
    except RestoreError:
        return False   # the backend itself will say what is wrong with it


def fuse_sources(parent: fusion.SourceView, others, request: SpawnRequest,
                 cancel=None) -> fusion.Fused:
    """The parent and every other source reprojected to the request's target at the
    parent's size, each through what the request's geometry gives it, and fused."""
    target = offset(parent.position, request.yaw, request.step)
    shape = parent.panorama.get().shape
    views = []
    for k, source in enumerate((parent, *others)):
        check_cancel(cancel)
        views.append(fusion.reproject(source, target, shape, request.warp_settings,
                                      parent=k == 0))
    return fusion.fuse(views, float(HOLE_STRETCH))


@dataclass(frozen=True)
class SpawnJob:
    """A spawn ready for a worker: the request, the parent's pixels and every other
    source (as refs, decoded in the worker), and the scene it makes a new version of."""

    request: SpawnRequest
    origin: tuple[float, float]
    panorama: ImageRef
    depth: ImageRef | None = None
    others: tuple[fusion.SourceView, ...] = ()
    replaces: str | None = None

    def run(self, progress=None, cancel=None) -> SpawnResult:
        result = spawn_scene(self.panorama.get(), self.request, progress, cancel,
                             self.depth.get() if self.depth is not None else None,
                             self.others, self.origin)
        return replace(result, replaces=self.replaces)


class PathBlocked(WorldError):
    """A move that would walk into a surface the parent's depth shows."""


def blocked_path(parent: Scene, yaw: float, step: float,
                 camera_height: float | None) -> PathBlocked | None:
    """Why a step from `parent` towards `yaw` would enter a surface its depth shows, or
    None (also without depth: a proxy has nothing to walk into)."""
    if parent.depth is None:
        return None
    from ..geometry.clearance import obstacle_ahead
    from ..geometry.camera import DEFAULT_CAMERA_HEIGHT
    height = camera_height if camera_height is not None else DEFAULT_CAMERA_HEIGHT
    obstacle = obstacle_ahead(parent.depth.get(), yaw, height)
    if obstacle is None or step <= obstacle.free:
        return None
    return PathBlocked(
        f"a step of {step:g} from {parent.title} towards {yaw % 360:g}° walks into a surface "
        f"{obstacle.distance:.2f} ahead (seen at {obstacle.yaw % 360:.0f}°, "
        f"{obstacle.pitch:+.0f}° in its panorama); at most {obstacle.free:.2f} is free there")


class PlaceTaken(WorldError):
    """A spawn towards a place that already holds a scene."""


def place_taken(there: Scene) -> PlaceTaken:
    """The refusal of a place `there` holds (`occupant`), naming it: by its cell when it has
    one, else by where it stands."""
    where = f"cell {there.cell}" if there.cell is not None else \
        f"the place at ({there.position[0]:+.3f}, {there.position[1]:+.3f})"
    return PlaceTaken(f"{where} already holds {named(there)}")


def occupant(world: World, position, cell, step: float,
             exclude: tuple[str, ...] = ()) -> Scene | None:
    """The scene already at a spawn's target: the one standing within a tenth of a step
    of its position (the nearest; on the grid or off), else the one in its grid cell."""
    found = nearest_first([s for s in world.scenes.values() if s.id not in exclude], position)
    if found and found[0][0] < max(0.1 * step, 0.01):
        return found[0][1]
    there = world.scene_at(cell) if cell is not None else None
    return there if there is not None and there.id not in exclude else None


def is_original(scene: Scene) -> bool:
    """Whether the scene's panorama came from outside — imported, added, the demo's render,
    the root photo — rather than a spawn's synthesis (or a prompt's)."""
    return scene.lineage.parent is None and scene.lineage.source != "prompt"


class OriginalScene(WorldError):
    """A re-heal of an original panorama that was not asked for as such."""


def reheal_request(world: World, scene_id: str, settings: RestoreSettings,
                   proxy: str = "auto", camera_height: float | None = None,
                   original: bool = False) -> SpawnRequest:
    """A request that rebuilds `scene_id` from every scene within reach, as a new version
    of it: from its parent when that is still there and near, else from its nearest
    scene. WorldError when no scene stands near enough to heal from; OriginalScene when the
    scene is an original panorama (`is_original`) and `original` does not say the user
    knows the result replaces a real image with a synthesis."""
    scene = world.scene(scene_id)
    if is_original(scene) and not original:
        source = scene.lineage.source or "the root"
        raise OriginalScene(
            f"{scene.title} ({scene_id}) is an original panorama ({source}): re-healing it "
            "replaces a real image with a synthesis from its neighbours")
    ids = [s.id for d, s in nearest_first(world.scenes.values(), scene.position)
           if s.id != scene_id and s.panorama is not None and 0 < d <= fusion.MAX_DISTANCE]
    if not ids:
        raise WorldError(f"no scene stands within {fusion.MAX_DISTANCE} of {named(scene)} to "
                         "re-heal it from")
    first = scene.lineage.parent
    parent = world.scene(first if first is not None and first in ids else ids[0])
    yaw, step = bearing(parent.position, scene.position)
    request = SpawnRequest.asked(world, parent, round(yaw % 360.0, 3), step, proxy,
                                 camera_height, settings=settings, cell=scene.cell,
                                 title=scene.title, sources="near", replace=True)
    # A re-heal has always fused every other source through its depth, whatever the proxy
    # (a spawn through a proxy the user chose does not): kept so.
    return replace(request, depth_sources=True)


def prepare_spawn(world: World, request: SpawnRequest) -> SpawnJob:
    """The job for `request` in `world` as it is: PlaceTaken (naming the scene) when the
    target holds a scene and the request does not replace it; a replacement spawns at
    that scene's own position, and is never one of its own sources."""
    parent = world.scene(request.parent)
    if parent.panorama is None:
        raise WorldError(f"{named(parent)} has no panorama to spawn from")
    cell, step = grid_move(world, parent, request.yaw, request.step, request.cell)
    request = replace(request, step=step, cell=cell)  # one cell is exactly the spacing
    target = offset(parent.position, request.yaw, request.step)
    there = occupant(world, target, cell, request.step)
    # A new place must be reachable; a scene already standing there was (a re-heal).
    if there is None and (blocked := blocked_path(
            parent, request.yaw, request.step, world.camera_height)) is not None:
        raise blocked   # (the world's camera height: the depth's own floor, not a proxy's)
    if there is not None:
        if there.id == parent.id:  # not a place to replace: the parent itself
            raise WorldError(f"a step of {request.step:g} stays at {named(parent)} itself")
        if not request.replace:
            raise place_taken(there)
        yaw, step = bearing(parent.position, there.position)
        request = replace(request, yaw=round(yaw % 360.0, 3), step=round(step, 4),
                          cell=there.cell)
        target = there.position
    others: tuple = ()
    if request.sources == "near":
        exclude = (there.id,) if there is not None else ()
        others = tuple(fusion.sources_near(world, target, parent.id,
                                           fusion.reach_for(request.step), exclude,
                                           with_depth=request.depth_sources))
    # The parent's depth travels only when it is the geometry (it is decoded in the worker).
    through = request.warp_settings.through(parent.depth is not None, parent=True)
    return SpawnJob(request, parent.position, parent.panorama,
                    parent.depth if through == "depth" else None, others,
                    there.id if there is not None else None)


def check_spawn(step: float, proxy: str = "sphere", camera_height: float | None = None,
                world: World | None = None,
                parent: Scene | None = None) -> tuple[float, WarpSettings]:
    """The step and geometry (`WarpSettings.asked`) checked for a spawn; WarpParameterError
    names what is wrong. The floor's height defaults to the world's; `auto` is the depth
    proxy when the parent has depth, else the floor — or, with no parent yet (a grow decides
    per parent), stays `auto`."""
    step = warp.check_step(step)
    geometry = WarpSettings.asked(proxy, camera_height,
                                  world.camera_height if world is not None else None)
    if parent is None:
        return step, geometry
    if geometry.proxy == "depth" and parent.depth is None:
        raise warp.WarpParameterError(f"{named(parent)} has no depth: import or estimate "
                                      "it, or use the floor or sphere proxy")
    return step, geometry.for_parent(parent.depth is not None)


def target_cell(world: World, parent: Scene, request: SpawnRequest):
    """The grid cell a spawn lands in: the requested one or the cardinal neighbour when the
    move is that many grid spacings (`grid_move`), else none (off-grid)."""
    cell = grid_move(world, parent, request.yaw, request.step, request.cell)[0]
    if cell is not None:
        there = world.scene_at(cell)
        if there is not None:
            raise place_taken(there)
    return cell


def make_spawned_scene(world: World, result: SpawnResult, scene_id: str | None = None) -> Scene:
    """Build (not add) the scene a finished spawn describes."""
    req = result.request
    parent = world.scene(req.parent)
    sid = scene_id or world.new_scene_id()
    lineage = Lineage(parent=req.parent, yaw=float(req.yaw) % 360.0, step=float(req.step),
                      proxy=req.proxy,
                      camera_height=req.camera_height if req.proxy == "floor" else None,
                      backend=result.backend, settings=dict(result.recorded),
                      seed=req.settings.seed if "seed" in settings_used(result.backend) else None,
                      seconds=round(result.seconds, 3), source="spawn",
                      sources=tuple({"id": i, "geometry": g, "share": sh}
                                    for i, g, sh in result.sources),
                      depth_check=dict(result.depth_check))
    return Scene(
        id=sid, title=req.title or f"{parent.title} → {_compass(req.yaw)}",
        position=offset(parent.position, req.yaw, req.step),
        cell=None if result.replaces else target_cell(world, parent, req),
        prompt=req.settings.prompt or parent.prompt,
        lineage=lineage, panorama=ImageRef(result.panorama),
        thumbnail=ImageRef(images.thumbnail(result.panorama)),
        distorted=ImageRef(result.distorted), stretch=ImageRef(result.stretch),
        depth=ImageRef(result.depth) if result.depth is not None else None,
        depth_origin="carried" if result.depth is not None else None,
        holes=ImageRef(result.holes) if result.holes is not None else None,
        source_map=ImageRef(result.source_map) if result.source_map is not None else None)


def links_for(world: World, scene: Scene, parent: str, grid_neighbours: bool = False):
    """The (a, b) pairs to link a new scene with: its parent, and optionally grid neighbours."""
    pairs = [(parent, scene.id), (scene.id, parent)]
    if grid_neighbours and scene.cell is not None:
        for other in scenes_around(world, scene.cell):
            if other.id not in (parent, scene.id):
                pairs += [(scene.id, other.id), (other.id, scene.id)]
    return pairs


def place_spawn(world: World, result: SpawnResult, grid_neighbours: bool = True):
    """The scene a finished spawn makes and the (a, b) links it gets, not yet added; None
    when its parent was deleted while it ran; PlaceTaken when its cell was filled."""
    req = result.request
    if req.parent not in world.scenes:
        return None
    scene = make_spawned_scene(world, result)
    return scene, links_for(world, scene, req.parent, grid_neighbours)


NEW_VERSION_FIELDS = ("panorama", "thumbnail", "distorted", "stretch", "depth",
                      "depth_origin", "holes", "source_map", "lineage")


def replacement(world: World, result: SpawnResult):
    """(scene id, changed fields, links to add) for a spawn that makes a new version of
    `result.replaces`: its images and lineage change; its id, title, place and links stay,
    and it gets linked with the parent. None when either scene was deleted meanwhile."""
    sid, req = result.replaces, result.request
    if sid is None or sid not in world.scenes or req.parent not in world.scenes:
        return None
    old = world.scene(sid)
    made = make_spawned_scene(world, result, sid)
    changes = {k: getattr(made, k) for k in NEW_VERSION_FIELDS}
    if old.depth is not None and (made.depth is None or old.depth_origin in ("exact",
                                                                             "estimated")):
        changes.pop("depth"), changes.pop("depth_origin")  # a given depth is worth more
    pairs = [p for p in [(req.parent, sid), (sid, req.parent)] if p not in world.links]
    return sid, changes, pairs


def add_placed(world: World, scene: Scene, pairs) -> Scene:
    spacing = spacing_set_by(world, scene)
    if spacing is not None:  # the first grid spawn sets the world's spacing
        world.set_grid_spacing(spacing)
    world.add_scene(scene)
    for a, b in pairs:
        world.add_link(a, b)
    return scene


def apply_spawn(world: World, result: SpawnResult, grid_neighbours: bool = False) -> Scene:
    """Add the spawned scene and its links to the world (or its new version)."""
    if result.replaces is not None:
        replaced = replacement(world, result)
        if replaced is None:
            raise WorldError(f"cannot make a new version of {result.replaces!r}: the world "
                             "changed while it ran")
        sid, changes, pairs = replaced
        world.update_scene(sid, **changes)
        for a, b in pairs:
            world.add_link(a, b)
        return world.scene(sid)
    placed = place_spawn(world, result, grid_neighbours)
    if placed is None:
        raise WorldError(f"cannot place the spawn from {result.request.parent!r}: the world "
                         "changed while it ran")
    return add_placed(world, *placed)


def _compass(yaw: float) -> str:
    names = ["N", "NE", "E", "SE", "S", "SW", "W", "NW"]
    return names[int(((yaw % 360) + 22.5) // 45) % 8]
