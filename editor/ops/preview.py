"""The live preview of a spawn: the distorted panorama it would start from, small (no Qt).

The same geometry as the spawn — the parent's warp, fused with the near sources when the
request says so (`editor.ops.fusion`) — on panoramas shrunk to the preview's width, with what
no source saw painted in one colour instead of inpainted, so the designer sees what
restoration will have to invent.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import fusion
from ..world.model import World
from .spawn import SpawnRequest, fuse_sources, prepare_spawn

HOLE_COLOUR = (255, 0, 255)  # BGR magenta


def preview_job(world: World, request: SpawnRequest, width: int):
    """What the preview needs, gathered in the owner's thread (references only; pixels are
    decoded and shrunk in the worker): a callable for a worker. A taken place previews as
    its new version would look (the spawn itself asks)."""
    job = prepare_spawn(world, replace(request, replace=True))
    parent = fusion.SourceView(request.parent, job.origin, job.panorama, job.depth)

    def run(progress=None, cancel=None) -> np.ndarray:
        req, small = job.request, fusion.shrunk(parent, width)
        if job.others:
            fused = fuse_sources(small, tuple(fusion.shrunk(o, width) for o in job.others), req,
                                 cancel)
            image, holes = fused.image, fused.holes
        else:
            warped = req.warp_settings.reproject(
                small.panorama.get(), req.yaw, req.step,
                small.depth.get() if small.depth is not None else None, parent=True)
            image, holes = warped.image, warped.holes
        if holes.any():
            image = image.copy()
            image[holes] = HOLE_COLOUR
        return image

    return run
