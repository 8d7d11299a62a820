"""The operations both the CLI and the editor use to grow a world (no Qt here).

- `check_spawn` validates what a user asked for (step, proxy, camera height);
- `spawn_scene` is the worker half: a frozen request and the parent's pixels in, a
  finished `SpawnResult` out; it touches no world;
- `place_spawn` is the owner's half: the new scene and the links it gets, built but not
  added (the CLI adds them with `apply_spawn`, the editor through an undo command);
- `grow_scenes` yields the results of a breadth-first grow one by one, from a snapshot
  (the CLI saves after each, the editor collects them into one undo step);
- `root_scene`, `world_from_panorama`, `world_from_prompt`, `demo_world` start worlds.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from . import images, synth, warp
from .depth import complete_holes
from .depth_warp import depth_warp
from .model import (CARDINALS, ImageRef, Lineage, Scene, World, WorldError, cell_towards,
                    free_cell, offset)
from .restore import (RestoreSettings, check_cancel, get_restorer, lineage_settings,
                      resolve_backend, settings_used)

DEMO_PROMPT = "a sunlit stone plaza with pillars, boxes and rocks under a clear sky"


@dataclass(frozen=True)
class SpawnRequest:
    parent: str
    yaw: float
    step: float
    proxy: str = "sphere"
    camera_height: float | None = None
    settings: RestoreSettings = field(default_factory=RestoreSettings)
    cell: tuple[int, int] | None = None      # None: the cardinal neighbour cell, if free
    title: str | None = None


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
    recorded: dict = field(default_factory=dict)   # the lineage's settings (lineage_settings)


HOLE_STRETCH = np.float32(1 / 16)  # holes count as magnified 16×: every backend fills them


def spawn_scene(parent_panorama: np.ndarray, request: SpawnRequest, progress=None,
                cancel=None, parent_depth: np.ndarray | None = None) -> SpawnResult:
    """Warp the parent's panorama to the new viewpoint and restore it. With the depth
    proxy, the parent's depth gives the geometry: disoccluded holes are filled (OpenCV
    inpainting first, then the backend restores them as badly magnified) and the new
    scene carries the warped depth, its holes completed from their far side."""
    t0 = time.perf_counter()
    check_cancel(cancel)
    carried = holes = None
    if request.proxy == "depth":
        if parent_depth is None:
            raise WorldError(f"scene {request.parent!r} has no depth for the depth proxy")
        dw = depth_warp(parent_panorama, parent_depth, request.yaw, request.step)
        holes = dw.holes
        distorted = cv2.inpaint(dw.image, holes.astype(np.uint8), 3, cv2.INPAINT_TELEA) \
            if holes.any() else dw.image
        stretch = np.where(holes, HOLE_STRETCH, dw.stretch).astype(np.float32)
        carried = complete_holes(dw.depth, holes)
    else:
        height = request.camera_height if request.proxy == "floor" else None
        distorted = warp.warp_panorama(parent_panorama, request.yaw, request.step,
                                       request.proxy, height)
        stretch = warp.stretch_map(parent_panorama.shape, request.yaw, request.step,
                                   request.proxy, height)
    check_cancel(cancel)
    backend = resolve_backend(request.settings.backend)
    restorer = get_restorer(backend)

    def restore_progress(done, total):
        if progress:
            progress(1 + done, 1 + total)

    if progress:
        progress(1, 2)
    restored = restorer.restore(distorted, stretch, request.settings, restore_progress, cancel,
                                holes=holes)
    # Recorded here, in the worker: the backend's notes may need its model loaded.
    return SpawnResult(request, restored, distorted, stretch, backend,
                       time.perf_counter() - t0, carried, holes,
                       lineage_settings(backend, request.settings))


PROXIES = ("auto", "sphere", "floor", "depth")


def check_spawn(step: float, proxy: str = "sphere", camera_height: float | None = None,
                world: World | None = None,
                parent: Scene | None = None) -> tuple[float, str, float | None]:
    """(step, proxy, camera height) checked for a spawn; WarpParameterError names what is
    wrong. The floor's height defaults to the world's; `auto` is the depth proxy when the
    parent has depth, else the floor — or, with no parent yet (a grow decides per parent),
    stays `auto` with the floor's height."""
    step = warp.check_step(step)
    if proxy == "auto":
        if parent is None:
            return step, "auto", check_spawn(step, "floor", camera_height, world)[2]
        proxy = "depth" if parent.depth is not None else "floor"
    if proxy == "depth":
        if parent is not None and parent.depth is None:
            raise warp.WarpParameterError(f"scene {parent.id!r} has no depth; use the sphere "
                                          "or floor proxy")
        return step, "depth", None
    if proxy == "floor" and camera_height is None and world is not None:
        camera_height = world.camera_height
    made = warp.Proxy.make(proxy, camera_height)
    return step, made.kind, made.camera_height


def target_cell(world: World, parent: Scene, request: SpawnRequest):
    """The grid cell a spawn lands in: the requested one, the cardinal neighbour, or off-grid."""
    if request.cell is not None:
        cell = (request.cell[0], request.cell[1])
    else:
        cell = cell_towards(parent.cell, request.yaw)
    if cell is not None and world.scene_at(cell) is not None:
        return None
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
                      seconds=round(result.seconds, 3), source="spawn")
    return Scene(
        id=sid, title=req.title or f"{parent.title} → {_compass(req.yaw)}",
        position=offset(parent.position, req.yaw, req.step),
        cell=target_cell(world, parent, req), prompt=req.settings.prompt or parent.prompt,
        lineage=lineage, panorama=ImageRef(result.panorama),
        thumbnail=ImageRef(images.thumbnail(result.panorama)),
        distorted=ImageRef(result.distorted), stretch=ImageRef(result.stretch),
        depth=ImageRef(result.depth) if result.depth is not None else None,
        depth_origin="carried" if result.depth is not None else None,
        holes=ImageRef(result.holes) if result.holes is not None else None)


def links_for(world: World, scene: Scene, parent: str, grid_neighbours: bool = False):
    """The (a, b) pairs to link a new scene with: its parent, and optionally grid neighbours."""
    pairs = [(parent, scene.id), (scene.id, parent)]
    if grid_neighbours and scene.cell is not None:
        for dc, dr in CARDINALS.values():
            other = world.scene_at((scene.cell[0] + dc, scene.cell[1] + dr))
            if other is not None and other.id not in (parent, scene.id):
                pairs += [(scene.id, other.id), (other.id, scene.id)]
    return pairs


def place_spawn(world: World, result: SpawnResult, grid_neighbours: bool = True):
    """The scene a finished spawn makes and the (a, b) links it gets, not yet added; None
    when its parent was deleted while it ran (a cell filled meanwhile puts it off-grid)."""
    req = result.request
    if req.parent not in world.scenes:
        return None
    scene = make_spawned_scene(world, result)
    return scene, links_for(world, scene, req.parent, grid_neighbours)


def add_placed(world: World, scene: Scene, pairs) -> Scene:
    world.add_scene(scene)
    for a, b in pairs:
        world.add_link(a, b)
    return scene


def apply_spawn(world: World, result: SpawnResult, grid_neighbours: bool = False) -> Scene:
    """Add the spawned scene and its links to the world."""
    placed = place_spawn(world, result, grid_neighbours)
    if placed is None:
        raise WorldError(f"cannot place the spawn from {result.request.parent!r}: the world "
                         "changed while it ran")
    return add_placed(world, *placed)


def _compass(yaw: float) -> str:
    names = ["N", "NE", "E", "SE", "S", "SW", "W", "NW"]
    return names[int(((yaw % 360) + 22.5) // 45) % 8]


# -- growing ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class GrowStep:
    parent_cell: tuple[int, int]
    cell: tuple[int, int]
    yaw: float


def plan_grow(world: World, start: str, rings: int) -> list[GrowStep]:
    """Missing cells within `rings` 4-neighbour moves of `start`, breadth first.

    Each step names the cell it grows from, which exists by the time it runs
    (either already, or made by an earlier step). Existing scenes are walked
    through, never replaced, so a plan made after an interruption resumes.
    """
    origin = world.scene(start)
    if origin.cell is None:
        raise WorldError(f"scene {start!r} is not on the grid; growing needs a grid cell")
    seen = {origin.cell}
    filled = {s.cell for s in world.scenes.values() if s.cell is not None}
    queue = deque([(origin.cell, 0)])
    steps = []
    while queue:
        cell, dist = queue.popleft()
        if dist == rings:
            continue
        for yaw, (dc, dr) in CARDINALS.items():
            nxt = (cell[0] + dc, cell[1] + dr)
            if nxt in seen:
                continue
            seen.add(nxt)
            if nxt not in filled:
                steps.append(GrowStep(cell, nxt, float(yaw)))
            queue.append((nxt, dist + 1))
    return steps


@dataclass(frozen=True)
class Grown:
    step: GrowStep
    result: SpawnResult

    def placed(self, world: World):
        """Into `world` as it is now: the parent found by its cell; None if gone or taken."""
        parent = world.scene_at(self.step.parent_cell)
        if parent is None or world.scene_at(self.step.cell) is not None:
            return None
        request = replace(self.result.request, parent=parent.id)
        return place_spawn(world, replace(self.result, request=request), grid_neighbours=True)


def grow_scenes(world: World, centre: str, rings: int, step: float, proxy: str = "sphere",
                camera_height: float | None = None, settings: RestoreSettings | None = None,
                progress=None, cancel=None, spawn_progress=None):
    """Yield a `Grown` per missing cell within `rings` of `centre`, breadth first.

    Reads only the world's panoramas (by cell, as planned at the start), so it runs on a
    snapshot in a worker; the scenes it made so far feed the next steps.
    """
    plan = plan_grow(world, centre, rings)
    sources = {s.cell: (s.panorama, s.depth) for s in world.scenes.values()
               if s.cell is not None and s.panorama is not None}
    made: dict[tuple[int, int], tuple] = {}
    settings = settings or RestoreSettings()
    for k, g in enumerate(plan):
        check_cancel(cancel)
        parent = world.scene_at(g.parent_cell)
        if g.parent_cell in made:
            pano, depth = made[g.parent_cell]
        else:
            ref, dref = sources[g.parent_cell]
            pano, depth = ref.get(), dref.get() if dref is not None else None
        kind = proxy if proxy != "auto" else ("depth" if depth is not None else "floor")
        request = SpawnRequest(parent.id if parent is not None else "?", g.yaw, step, kind,
                               camera_height if kind == "floor" else None, settings,
                               cell=g.cell)
        result = spawn_scene(pano, request, spawn_progress, cancel, depth)
        made[g.cell] = (result.panorama, result.depth)
        if progress:
            progress(k + 1, len(plan))
        yield Grown(g, result)


# -- new worlds ------------------------------------------------------------------------------
def root_scene(world: World, panorama: np.ndarray, title: str, source: str,
               cell: tuple[int, int] | None = (0, 0), prompt: str | None = None,
               encoded: tuple[str, bytes] | None = None) -> Scene:
    """A scene with no parent (a world's first, or an imported panorama), not yet added:
    the next free id, the given cell or the free cell below the grid. `encoded` is the
    panorama's own file (images.source_bytes), kept as is by the world file."""
    pano = images.from_array(panorama)
    if pano is not panorama:
        encoded = None  # normalised: the pixels are no longer the file's
    return Scene(world.new_scene_id(), title, (0.0, 0.0), free_cell(world, cell),
                 world.prompt if prompt is None else prompt, Lineage(source=source),
                 ImageRef(pano, encoded=encoded), ImageRef(images.thumbnail(pano)))


def world_from_panorama(panorama: np.ndarray, title: str = "Untitled world", prompt: str = "",
                        source: str = "import", scene_title: str = "Start",
                        encoded: tuple[str, bytes] | None = None) -> World:
    world = World(title, prompt)
    world.add_scene(root_scene(world, panorama, scene_title, source, encoded=encoded))
    return world


def world_from_prompt(prompt: str, model, width: int = 1024, settings: RestoreSettings | None
                      = None, title: str | None = None, progress=None, cancel=None) -> World:
    """A new world whose first panorama a Stable Diffusion model generates (txt2img)."""
    from . import diffusion
    settings = replace(settings or RestoreSettings(), prompt=prompt)
    pano = diffusion.txt2img(diffusion.load_pipeline(model), settings, width, progress, cancel)
    return world_from_panorama(pano, title or prompt[:40], prompt,
                               f"prompt:seed={settings.seed}")


def world_from_image(path, title: str | None = None, prompt: str = "") -> World:
    path = Path(path)
    pano = images.load_panorama(path)
    return world_from_panorama(pano, title or path.stem, prompt, f"import:{path.name}",
                               scene_title=path.stem, encoded=images.source_bytes(path, pano))


def demo_world(width: int = 2048, seed: int = 0, title: str = "Demo world",
               supersample: int = synth.DEMO_SUPERSAMPLE) -> World:
    """The built-in world: one scene of the procedural plaza (antialiased), ready to grow."""
    render = synth.render_demo(0.0, 0.0, width, seed=seed, supersample=supersample)
    world = world_from_panorama(render.image, title, DEMO_PROMPT, f"demo:seed={seed}", "Plaza")
    # The renderer knows the true distance of every pixel: the demo world starts with it.
    world.update_scene("s1", depth=ImageRef(render.depth), depth_origin="exact")
    return world
