"""The live preview of a spawn: the distorted panorama it would start from, small (no Qt).

The same geometry as the spawn — the parent's warp, fused with the near sources when the
request says so (`editor.fusion`) — on panoramas shrunk to the preview's width, with what
no source saw painted in one colour instead of inpainted, so the designer sees what
restoration will have to invent.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from . import fusion
from .depth_warp import depth_warp
from .model import ImageRef, World, offset
from .spawn import SpawnRequest, prepare_spawn
from .warp import warp_panorama

HOLE_COLOUR = (255, 0, 255)  # BGR magenta


def _small(ref: ImageRef | None, width: int, nearest: bool = False):
    if ref is None:
        return None
    image = ref.get()
    if image.shape[1] <= width:
        return image
    return cv2.resize(image, (width, width // 2), interpolation=cv2.INTER_NEAREST
                      if nearest else cv2.INTER_AREA)


def _shrunk(view: fusion.SourceView, width: int) -> fusion.SourceView:
    depth = _small(view.depth, width, nearest=True)
    return fusion.SourceView(view.id, view.position, ImageRef(_small(view.panorama, width)),
                             ImageRef(depth) if depth is not None else None)


def preview_job(world: World, request: SpawnRequest, width: int):
    """What the preview needs, gathered in the owner's thread: a callable for a worker.
    A taken place previews as its new version would look (the spawn itself asks)."""
    job = prepare_spawn(world, replace(request, replace=True))
    parent = _shrunk(fusion.SourceView(request.parent, job.origin, job.panorama, job.depth),
                     width)
    others = tuple(job.others)

    def run(progress=None, cancel=None) -> np.ndarray:
        req = job.request
        if others:
            target = offset(job.origin, req.yaw, req.step)
            views = [fusion.reproject(v, target, parent.panorama.shape, req.proxy,
                                      req.camera_height)
                     for v in (parent, *(_shrunk(o, width) for o in others))]
            fused = fusion.fuse(views, 1 / 16)
            image, holes = fused.image.copy(), fused.holes
        elif parent.depth is not None:
            out = depth_warp(parent.panorama.get(), parent.depth.get(), req.yaw, req.step)
            image, holes = out.image.copy(), out.holes
        else:
            return warp_panorama(parent.panorama.get(), req.yaw, req.step, req.proxy,
                                 req.camera_height if req.proxy == "floor" else None)
        image[holes] = HOLE_COLOUR
        return image

    return run
