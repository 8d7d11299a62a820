"""Unroll's own web tour: index.html + the project's WebGL viewer (resources/web), written
and read back (an exact round trip).

Panoramas travel as data: URIs in scenes/NAME-W.js (so the tour opens from file://, where
browsers refuse WebGL textures from image files), several widths per scene for devices with
smaller texture limits. A scene with depth also ships its surface grid (`web_depth`, a PNG
as a data: URI in scenes/NAME-depth.js), from which the viewer builds its mesh. World data
is embedded as JSON with <, > and & escaped, and the viewer sets all text with textContent.
The depth reads back at the tour's resolution (the grid resized to the panorama).
"""

from __future__ import annotations

import base64
import binascii
import html
import json
import re
from pathlib import Path

import numpy as np

from ..world.depth import ORIGINS
from ..world.depth import check as depth_check
from ..world.images import fit_width
from ..world.model import ImageRef, World, grid_step
from ..base.paths import resource
from . import web_depth
from .bundle import (Builder, TourImportError, inside, jpeg_with_gpano, json_for_html,
                     pano_from_bytes, read_text, scene_order, scenes_in_order)
from .jsobject import parse_js_object
from .records import WebScene, WebWorld, parse

WEB_FORMAT = "unroll-web-1"


def levels_for(width: int) -> list[int]:
    """Widths to offer: the full one, and 4096 / 2048 below it for smaller texture limits."""
    return [width] + [w for w in (4096, 2048) if w < width]


def world_json(world: World, levels: dict, depths: dict) -> dict:
    return {
        "format": WEB_FORMAT, "title": world.title, "prompt": world.prompt,
        "start": world.start if world.start in world.scenes else scene_order(world)[0],
        # What the viewer must agree on with Python comes with the data, never copied in JS.
        "camera_height": world.camera_height, "grid_step": grid_step(world),
        "depth_encoding": web_depth.encoding(),
        "scenes": [{"id": s.id, "title": s.title, "prompt": s.prompt,
                    "position": list(s.position), "cell": list(s.cell) if s.cell else None,
                    "levels": levels[s.id], "depth": depths.get(s.id)}
                   for s in (world.scenes[i] for i in scene_order(world))],
        "links": [{"from": l.source, "to": l.target, "yaw": l.yaw, "distance": l.distance}
                  for l in world.links.values()
                  if l.source in world.scenes and l.target in world.scenes],
    }


# The viewer's plain scripts, in the order they load (each adds itself to window.Unroll:
# module scripts are refused from file://), then its style.
VIEWER_SCRIPTS = ("unroll-geometry.js", "unroll-loader.js", "unroll-renderer.js", "unroll-flat.js",
                  "unroll-xr.js", "unroll-ui.js", "unroll-viewer.js")
VIEWER_FILES = (*VIEWER_SCRIPTS, "unroll-viewer.css")
WEB_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="Unroll">
<title>{title}</title>
<link rel="stylesheet" href="unroll-viewer.css">
</head>
<body>
<canvas id="unroll-canvas" tabindex="0" aria-label="360° view; drag or use the arrow keys to look around"></canvas>
<div id="unroll-hotspots"></div>
<nav id="unroll-panel" aria-label="Scenes">
  <h1 id="unroll-world-title"></h1>
  <h2 id="unroll-scene-title"></h2>
  <p id="unroll-prompt"></p>
  <ul id="unroll-list"></ul>
</nav>
<button id="unroll-fullscreen" type="button" aria-label="Full screen"><svg width="16" height="16" viewBox="0 0 16 16" aria-hidden="true"><path d="M1 6V1h5M10 1h5v5M15 10v5h-5M6 15H1v-5" fill="none" stroke="currentColor" stroke-width="2"/></svg></button>
<button id="unroll-vr" type="button" hidden>Enter VR</button>
<canvas id="unroll-minimap" width="160" height="160" aria-label="Map of the world"></canvas>
<div id="unroll-status" role="status"></div>
<script id="unroll-world" type="application/json">{world}</script>
{scripts}
</body>
</html>
"""


def write_depth(scene, stem: str, pano_width: int, writer) -> dict | None:
    """The scene's surface grid as scenes/STEM-depth.js, and its entry in the world data."""
    if scene.depth is None:
        return None
    depth = scene.depth.get()
    width = web_depth.grid_width(pano_width, depth.shape[1])
    uri = "data:image/png;base64," + base64.b64encode(web_depth.encode(depth, width)).decode()
    name = f"scenes/{stem}-depth.js"
    writer.write(name, f"UnrollViewer.depth({json.dumps(scene.id)}, \"{uri}\");\n")
    return {"width": width, "file": name, "origin": scene.depth_origin}


def write(world, writer, max_width=None, progress=None, cancel=None):
    levels, depths = {}, {}
    for scene, stem, pano in scenes_in_order(world, max_width, progress, cancel):
        depths[scene.id] = write_depth(scene, stem, pano.shape[1], writer)
        entries = []
        for width in levels_for(pano.shape[1]):
            img = fit_width(pano, width)
            uri = "data:image/jpeg;base64," + base64.b64encode(jpeg_with_gpano(img)).decode()
            name = f"scenes/{stem}-{img.shape[1]}.js"
            writer.write(name, f"UnrollViewer.image({json.dumps(scene.id)}, {img.shape[1]}, "
                               f"\"{uri}\");\n")
            entries.append({"width": img.shape[1], "file": name})
        levels[scene.id] = entries
    for asset in VIEWER_FILES:
        writer.write(asset, resource(f"web/{asset}").read_bytes())
    data = world_json(world, levels, depths)
    # No static <script> for the start panorama: the viewer loads the level the device can
    # hold, once (a static tag it could not see yet loaded it a second time); the script
    # it adds still holds the page's load event until the first view is drawn.
    scripts = "\n".join(f'<script src="{name}"></script>' for name in VIEWER_SCRIPTS)
    page = WEB_PAGE.format(title=html.escape(world.title), world=json_for_html(data),
                           scripts=scripts)
    writer.write("index.html", page)


def _base64(text: str, file: str, what: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except binascii.Error:
        raise TourImportError(f"{what}: {file} holds a data URI that is not valid base64") \
            from None


def read_depth(root: Path, sc: WebScene, shape, what: str) -> np.ndarray:
    """A scene's depth from its grid, at the panorama's size (nearest, as depth files are
    resized): the tour's resolution, not the world's."""
    assert sc.depth is not None
    script = read_text(inside(root, sc.depth.file, what, "depth file"))
    if not script.lstrip().startswith(f"UnrollViewer.depth({json.dumps(sc.id)},"):
        raise TourImportError(f"{what}: {sc.depth.file} is not the depth of scene {sc.id!r}"
                              " (the viewer would wait for it forever)")
    uri = re.search(r'"data:image/png;base64,([A-Za-z0-9+/=]+)"', script)
    grid = web_depth.decode(_base64(uri.group(1), sc.depth.file, what)) if uri else None
    if grid is None:
        raise TourImportError(f"{what}: {sc.depth.file} holds no depth grid")
    return depth_check(grid, shape, f"{what}: scene {sc.id}")


def read(root: Path, page: str, what: str) -> World:
    """The world an Unroll web bundle holds (an exact round trip of what `write` wrote)."""
    m = re.search(r'<script id="unroll-world" type="application/json">(.*?)</script>', page,
                  re.S)
    if not m:
        raise TourImportError(f"{what}: the page holds no Unroll world data")
    data = parse(WebWorld, parse_js_object(m.group(1), what), what)
    b = Builder(data.title, what)
    b.world.prompt = data.prompt
    b.world.camera_height = data.camera_height
    cells: dict[tuple[int, int], str] = {}
    for sc in data.scenes:
        level = max(sc.levels, key=lambda lv: lv.width)
        script = read_text(inside(root, level.file, what))
        if not script.lstrip().startswith(f"UnrollViewer.image({json.dumps(sc.id)},"):
            raise TourImportError(f"{what}: {level.file} is not an image of scene {sc.id!r}")
        uri = re.search(r'"data:image/jpeg;base64,([A-Za-z0-9+/=]+)"', script)
        if not uri:
            raise TourImportError(f"{what}: {level.file} holds no image")
        pano, encoded = pano_from_bytes(_base64(uri.group(1), level.file, what),
                                        f"{what}: scene {sc.id}")
        if sc.cell is not None and sc.cell in cells:
            raise TourImportError(f"{what}: scenes {cells[sc.cell]!r} and {sc.id!r} are both "
                                  f"in cell {sc.cell}")
        b.add(sc.id, sc.title if sc.title is not None else sc.id, pano, "import:unroll-web",
              sc.prompt, encoded)
        scene = b.world.scenes[sc.id]
        if sc.depth is not None:
            scene.depth = ImageRef(read_depth(root, sc, pano.shape, what))
            scene.depth_origin = sc.depth.origin if sc.depth.origin in ORIGINS else "carried"
        scene.position, scene.cell = sc.position, sc.cell
        if sc.cell is not None:
            cells[sc.cell] = sc.id
    world = b.world
    for link in data.links:
        if link.source in world.scenes and link.target in world.scenes \
                and link.source != link.target:
            world.add_link(link.source, link.target, link.yaw, link.distance)
    if not world.scenes:
        raise TourImportError(f"{what}: the bundle has no scenes")
    world.start = data.start if data.start in world.scenes else next(iter(world.scenes))
    return world
