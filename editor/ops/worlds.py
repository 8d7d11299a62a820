"""Starting worlds (no Qt here): a world's first scene from a panorama, an image file, a
prompt (txt2img) or the procedural demo world, and `root_scene` for any scene without a
parent (imports, known panoramas).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..world import images
from ..geometry import synth
from ..world.model import ImageRef, Lineage, Scene, World, free_cell
from ..restoration.restore import RestoreSettings

DEMO_PROMPT = "a sunlit stone plaza with pillars, boxes and rocks under a clear sky"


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
    from ..restoration import diffusion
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
