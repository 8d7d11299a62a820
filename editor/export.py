"""World bundles: the offline web tour, Pannellum and Marzipano tours (pure Python).

Every format is written scene by scene (one panorama in memory at a time), with
progress and cancellation, into a temporary folder or zip next to the target
that is renamed into place only when complete: a failed or cancelled export
leaves nothing behind and never a half-written bundle. Every JPEG carries
GPano XMP (editor.gpano).

- web: index.html + the project's WebGL viewer (resources/web), panoramas as
  data: URIs in scenes/ID-W.js (so it opens from file://, where browsers refuse
  WebGL textures from image files), several widths per scene for devices with
  smaller texture limits. World data is embedded as JSON with <, > and &
  escaped, and the viewer sets all text with textContent.
- pannellum: tour.json + images/ID.jpg + index.html with the vendored Pannellum
  2.5.7 (the config is inlined too, since fetch() of tour.json fails from file://;
  Pannellum itself needs a web server for its textures).
- marzipano: the Marzipano Tool's layout — data.js (APP_DATA with levels and
  faceSize; radians, Marzipano's pitch sign: positive looks down), cube tiles
  tiles/ID/{z}/{f}/{y}/{x}.jpg and tiles/ID/preview.jpg (editor.cubemap) — plus
  index.html / index.js with the vendored Marzipano 0.10.2, and images/ID.jpg.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import re
import shutil
import tempfile
import zipfile
from collections import deque
from pathlib import Path, PurePosixPath

import cv2
import numpy as np

from . import gpano
from .model import World, floor_pitch, grid_step
from .paths import resource
from .restore import check_cancel

FORMATS = ("web", "pannellum", "marzipano")
WEB_FORMAT = "unroll-web-1"
LEVEL_MIN = 1024
JPEG_QUALITY = 88


class ExportError(Exception):
    """An export that cannot be done; nothing was written."""


def scene_order(world: World) -> list[str]:
    """The start scene first, then breadth first along links, then the rest."""
    if not world.scenes:
        return []
    start = world.start if world.start in world.scenes else next(iter(world.scenes))
    seen, queue, order = {start}, deque([start]), []
    while queue:
        sid = queue.popleft()
        order.append(sid)
        for link in sorted(world.links_from(sid), key=lambda l: l.target):
            if link.target not in seen and link.target in world.scenes:
                seen.add(link.target)
                queue.append(link.target)
    return order + [s for s in world.scenes if s not in seen]


SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def file_names(order: list[str]) -> dict[str, str]:
    """A file-name stem per scene id: the id itself when it is plainly safe (letters, digits,
    - and _) and unique ignoring case, else `scene-N` by export order. Ids are data, never
    paths: a hostile id (`../x`, `CON`, HTML) only ever reaches a file name through here."""
    names, taken = {}, set()
    for sid in order:  # plain ids first, so a fallback never takes a plain id's name
        if SAFE_NAME.fullmatch(sid) and sid.lower() not in taken:
            names[sid] = sid
            taken.add(sid.lower())
    k = 0
    for sid in order:
        while sid not in names:
            k += 1
            if f"scene-{k}" not in taken:
                names[sid] = f"scene-{k}"
                taken.add(names[sid])
    return names


def check_member(name: str) -> PurePosixPath:
    """A bundle-relative path made by the exporter: relative, no '..', no hidden parts."""
    path = PurePosixPath(name)
    if path.is_absolute() or not path.parts or any(
            p in ("", ".", "..") or p.startswith(".") or not re.fullmatch(r"[A-Za-z0-9._-]+", p)
            for p in path.parts):
        raise ExportError(f"refusing to write {name!r}: not a plain path inside the bundle")
    return path


def jpeg_with_gpano(image: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ExportError("JPEG encoding failed")
    return gpano.add_to_jpeg(buf.tobytes(), image.shape[1], image.shape[0], 0.0)


def fit_width(image: np.ndarray, max_width: int | None) -> np.ndarray:
    if max_width and image.shape[1] > max_width:
        w = max(2, max_width // 2 * 2)
        return cv2.resize(image, (w, w // 2), interpolation=cv2.INTER_AREA)
    return image


def levels_for(width: int) -> list[int]:
    """Widths to offer: the full one, and 4096 / 2048 below it for smaller texture limits."""
    return [width] + [w for w in (4096, 2048) if w < width]


def json_for_html(data) -> str:
    """JSON safe inside <script type="application/json">: no </script>, no HTML parsing."""
    text = json.dumps(data, ensure_ascii=False, allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


# -- writers ---------------------------------------------------------------------------------
class FolderWriter:
    def __init__(self, target: Path):
        self.target = target
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
        os.chmod(self.tmp, 0o755)  # mkdtemp makes it private; a bundle is for sharing

    def write(self, name: str, data: bytes | str) -> None:
        path = self.tmp / check_member(name)
        if self.tmp.resolve() not in path.resolve().parents:
            raise ExportError(f"refusing to write {name!r}: it leaves the bundle folder")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)

    def commit(self) -> None:
        if self.target.exists():
            old = self.target.with_name(f".{self.target.name}.old-{os.getpid()}")
            os.replace(self.target, old)
            os.replace(self.tmp, self.target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp, self.target)

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


class ZipWriter:
    def __init__(self, target: Path):
        self.target = target
        fd, name = tempfile.mkstemp(prefix=f".{target.name}.tmp-", dir=target.parent)
        os.close(fd)
        self.tmp = Path(name)
        os.chmod(self.tmp, 0o644)
        self.zip = zipfile.ZipFile(self.tmp, "w")

    def write(self, name: str, data: bytes | str) -> None:
        check_member(name)
        raw = data.encode("utf-8") if isinstance(data, str) else data
        kind = zipfile.ZIP_STORED if name.endswith(".jpg") else zipfile.ZIP_DEFLATED
        self.zip.writestr(name, raw, compress_type=kind)

    def commit(self) -> None:
        self.zip.close()
        os.replace(self.tmp, self.target)

    def abort(self) -> None:
        self.zip.close()
        self.tmp.unlink(missing_ok=True)


# -- the export ------------------------------------------------------------------------------
def export_world(world: World, out, fmt: str = "web", as_zip: bool = False,
                 max_width: int | None = None, progress=None, cancel=None,
                 overwrite: bool = True) -> Path:
    """Write `world` as a bundle at `out` (a folder, or out.zip with `as_zip`)."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r} (choose from {', '.join(FORMATS)})")
    if not world.scenes:
        raise ExportError("the world has no scenes to export")
    out = Path(out)
    if as_zip and out.suffix.lower() != ".zip":
        out = out.with_name(out.name + ".zip")
    if out.exists() and not overwrite:
        raise ExportError(f"{out}: already exists")
    if out.exists() and (out.is_dir() != (not as_zip)):
        raise ExportError(f"{out}: exists and is a {'folder' if out.is_dir() else 'file'}")
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = ZipWriter(out) if as_zip else FolderWriter(out)
    try:
        {"web": _web, "pannellum": _pannellum, "marzipano": _marzipano}[fmt](
            world, writer, max_width, progress, cancel)
        check_cancel(cancel)
        writer.commit()
    except BaseException:
        writer.abort()
        raise
    return out


def _scenes(world: World, max_width, progress, cancel):
    """(scene, file-name stem, panorama) in export order; one panorama in memory at a time."""
    order = scene_order(world)
    names = file_names(order)
    for n, sid in enumerate(order):
        check_cancel(cancel)
        scene = world.scenes[sid]
        if scene.panorama is None:
            raise ExportError(f"scene {sid} ({scene.title}) has no panorama")
        was_loaded = scene.panorama.loaded
        pano = fit_width(scene.panorama.get(), max_width)
        yield scene, names[sid], pano
        if not was_loaded:
            scene.panorama.release()
        if progress:
            progress(n + 1, len(order))


def world_json(world: World, levels: dict) -> dict:
    return {
        "format": WEB_FORMAT, "title": world.title, "prompt": world.prompt,
        "start": world.start if world.start in world.scenes else scene_order(world)[0],
        "camera_height": world.camera_height, "grid_step": grid_step(world),
        "scenes": [{"id": s.id, "title": s.title, "prompt": s.prompt,
                    "position": list(s.position), "cell": list(s.cell) if s.cell else None,
                    "levels": levels[s.id]}
                   for s in (world.scenes[i] for i in scene_order(world))],
        "links": [{"from": l.source, "to": l.target, "yaw": l.yaw, "distance": l.distance}
                  for l in world.links.values()
                  if l.source in world.scenes and l.target in world.scenes],
    }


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
<canvas id="unroll-minimap" width="160" height="160" aria-label="Map of the world"></canvas>
<div id="unroll-status" role="status"></div>
<script id="unroll-world" type="application/json">{world}</script>
<script src="unroll-viewer.js"></script>
<script src="{first}"></script>
</body>
</html>
"""


def _web(world, writer, max_width, progress, cancel):
    levels = {}
    for scene, stem, pano in _scenes(world, max_width, progress, cancel):
        entries = []
        for width in levels_for(pano.shape[1]):
            img = fit_width(pano, width)
            uri = "data:image/jpeg;base64," + base64.b64encode(jpeg_with_gpano(img)).decode()
            name = f"scenes/{stem}-{img.shape[1]}.js"
            writer.write(name, f"UnrollViewer.image({json.dumps(scene.id)}, {img.shape[1]}, "
                               f"\"{uri}\");\n")
            entries.append({"width": img.shape[1], "file": name})
        levels[scene.id] = entries
    for asset in ("unroll-viewer.js", "unroll-viewer.css"):
        writer.write(asset, resource(f"web/{asset}").read_bytes())
    data = world_json(world, levels)
    # The start scene's panorama loads with the page (a level most devices can hold).
    start_levels = levels[data["start"]]
    first = next((l for l in start_levels if l["width"] <= 4096), start_levels[-1])["file"]
    page = WEB_PAGE.format(title=html.escape(world.title), world=json_for_html(data),
                           first=html.escape(first))
    writer.write("index.html", page)


def pannellum_config(world: World) -> dict:
    order = scene_order(world)
    names = file_names(order)
    scenes = {}
    for sid in order:
        s = world.scenes[sid]
        spots = []
        for l in world.links_from(sid):
            if l.target not in world.scenes:
                continue
            spots.append({"pitch": round(floor_pitch(l.distance, world.camera_height), 3),
                          "yaw": round((l.yaw + 180) % 360 - 180, 3), "type": "scene",
                          "text": world.scenes[l.target].title, "sceneId": l.target,
                          "targetYaw": round((l.yaw + 180) % 360 - 180, 3), "targetPitch": 0})
        scenes[sid] = {"title": s.title, "type": "equirectangular",
                       "panorama": f"images/{names[sid]}.jpg", "yaw": 0, "northOffset": 0,
                       "hotSpots": spots}
    # Pannellum puts titles and hotspot texts into innerHTML unless escapeHTML is set, and
    # reads it from the top level of the configuration only (not from "default").
    return {"escapeHTML": True,
            "default": {"firstScene": order[0], "sceneFadeDuration": 800, "autoLoad": True,
                        "author": "Unroll", "title": world.title},
            "scenes": scenes}


PANNELLUM_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<link rel="stylesheet" href="pannellum/pannellum.css">
<style>html, body, #panorama {{ margin: 0; width: 100%; height: 100%; }}</style>
</head>
<body>
<div id="panorama"></div>
<script id="tour" type="application/json">{config}</script>
<script src="pannellum/pannellum.js"></script>
<script>
// The same configuration as tour.json, inlined: fetch() of a local file fails from file://.
pannellum.viewer("panorama", JSON.parse(document.getElementById("tour").textContent));
</script>
</body>
</html>
"""


def _pannellum(world, writer, max_width, progress, cancel):
    for scene, stem, pano in _scenes(world, max_width, progress, cancel):
        writer.write(f"images/{stem}.jpg", jpeg_with_gpano(pano))
    config = pannellum_config(world)
    writer.write("tour.json", json.dumps(config, indent=2, ensure_ascii=False))
    for name in ("pannellum.js", "pannellum.css", "LICENSE"):
        writer.write(f"pannellum/{name}", resource(f"vendor/pannellum/{name}").read_bytes())
    writer.write("index.html", PANNELLUM_PAGE.format(title=html.escape(world.title),
                                                     config=json_for_html(config)))


TILE = 512
PREVIEW = 256


def marzipano_levels(face_size: int) -> list[dict]:
    """The Marzipano Tool's pyramid: a 256 fallback, then 512, 1024, … up to the face size."""
    levels = [{"tileSize": PREVIEW, "size": PREVIEW, "fallbackOnly": True}]
    size = TILE
    while size <= face_size:
        levels.append({"tileSize": TILE, "size": size})
        size *= 2
    return levels


def face_size_for(width: int) -> int:
    """A power of two near a quarter of the panorama width (≥ 512)."""
    return max(TILE, 2 ** int(round(math.log2(max(width // 4, 1)))))


def marzipano_data(world: World, face_sizes: dict) -> dict:
    """APP_DATA; a scene's Marzipano `id` is its file-name stem, since Marzipano's own page
    builds the tile URLs from it (`tiles/ID/…`)."""
    order = scene_order(world)
    names = file_names(order)
    scenes = []
    for sid in order:
        s = world.scenes[sid]
        hotspots = []
        for l in world.links_from(sid):
            if l.target in world.scenes:
                yaw = math.radians((l.yaw + 180) % 360 - 180)
                pitch = -math.radians(floor_pitch(l.distance, world.camera_height))
                hotspots.append({"yaw": round(yaw, 6), "pitch": round(pitch, 6), "rotation": 0,
                                 "target": names[l.target]})
        scenes.append({"id": names[sid], "name": s.title,
                       "levels": marzipano_levels(face_sizes[sid]),
                       "faceSize": face_sizes[sid],
                       "initialViewParameters": {"yaw": 0, "pitch": 0, "fov": math.pi / 2},
                       "linkHotspots": hotspots, "infoHotspots": []})
    return {"scenes": scenes, "name": world.title,
            "settings": {"mouseViewMode": "drag", "autorotateEnabled": False,
                         "fullscreenButton": True, "viewControlButtons": False}}


MARZIPANO_JS = """'use strict';
// Marzipano tour generated by Unroll, in the Marzipano Tool's layout:
// tiles/{scene}/{z}/{f}/{y}/{x}.jpg cube tiles and tiles/{scene}/preview.jpg.
(function () {
  var data = window.APP_DATA;
  var viewer = new Marzipano.Viewer(document.getElementById('pano'),
                                    {controls: {mouseViewMode: data.settings.mouseViewMode}});
  var scenes = Object.create(null);  // keyed by id: no inherited names such as "constructor"
  data.scenes.forEach(function (s) {
    var source = Marzipano.ImageUrlSource.fromString('tiles/' + s.id + '/{z}/{f}/{y}/{x}.jpg',
      {cubeMapPreviewUrl: 'tiles/' + s.id + '/preview.jpg'});
    var geometry = new Marzipano.CubeGeometry(s.levels);
    var limiter = Marzipano.RectilinearView.limit.traditional(s.faceSize, 120 * Math.PI / 180);
    var view = new Marzipano.RectilinearView(s.initialViewParameters, limiter);
    var scene = viewer.createScene({source: source, geometry: geometry, view: view, pinFirstLevel: true});
    scenes[s.id] = {data: s, scene: scene, view: view};
  });
  data.scenes.forEach(function (s) {
    s.linkHotspots.forEach(function (h) {
      var el = document.createElement('button');
      el.className = 'link-hotspot';
      el.dataset.scene = h.target;
      el.setAttribute('aria-label', 'Go to ' + scenes[h.target].data.name);
      el.textContent = scenes[h.target].data.name;
      el.addEventListener('click', function () { go(h.target, h.yaw); });
      scenes[s.id].scene.hotspotContainer().createHotspot(el, {yaw: h.yaw, pitch: h.pitch});
    });
  });
  function go(id, yaw) {
    var t = scenes[id];
    if (yaw !== undefined) t.view.setYaw(yaw);
    t.scene.switchTo({transitionDuration: 800});
    document.getElementById('title').textContent = t.data.name;
    document.body.dataset.scene = id;
  }
  window.tour = {scenes: scenes, go: go};  // for scripts and tests
  go(data.scenes[0].id);
})();
"""

MARZIPANO_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>
html, body, #pano {{ margin: 0; width: 100%; height: 100%; background: #111; }}
#title {{ position: fixed; left: 12px; top: 12px; color: #fff; font: 600 16px sans-serif;
  background: rgba(0,0,0,.5); padding: 6px 10px; border-radius: 8px; }}
.link-hotspot {{ background: rgba(64,156,255,.8); color: #fff; border: 2px solid #fff;
  border-radius: 16px; padding: 4px 10px; cursor: pointer; transform: translate(-50%, -50%); }}
</style>
</head>
<body>
<div id="pano"></div>
<div id="title"></div>
<script src="vendor/marzipano.js"></script>
<script src="data.js"></script>
<script src="index.js"></script>
</body>
</html>
"""


def _marzipano_tiles(writer, sid: str, pano: np.ndarray, face_size: int) -> None:
    from .cubemap import FACES, face_from_equirect
    faces = {f: face_from_equirect(pano, f, face_size) for f in FACES}
    for z, level in enumerate(marzipano_levels(face_size)):
        size, tile = level["size"], level["tileSize"]
        for f, img in faces.items():
            scaled = img if size == face_size else cv2.resize(img, (size, size),
                                                              interpolation=cv2.INTER_AREA)
            for y in range(size // tile):
                for x in range(size // tile):
                    crop = scaled[y * tile:(y + 1) * tile, x * tile:(x + 1) * tile]
                    ok, buf = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                    writer.write(f"tiles/{sid}/{z}/{f}/{y}/{x}.jpg", buf.tobytes())
    strip = np.concatenate([cv2.resize(faces[f], (PREVIEW, PREVIEW), interpolation=cv2.INTER_AREA)
                            for f in FACES], axis=0)
    ok, buf = cv2.imencode(".jpg", strip, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    writer.write(f"tiles/{sid}/preview.jpg", buf.tobytes())


def _marzipano(world, writer, max_width, progress, cancel):
    face_sizes = {}
    for scene, stem, pano in _scenes(world, max_width, progress, cancel):
        face_sizes[scene.id] = face_size_for(pano.shape[1])
        _marzipano_tiles(writer, stem, pano, face_sizes[scene.id])
        # The panorama itself too, as a GPano JPEG for sharing.
        writer.write(f"images/{stem}.jpg", jpeg_with_gpano(pano))
    data = marzipano_data(world, face_sizes)
    writer.write("data.js", "var APP_DATA = " + json.dumps(data, indent=2, ensure_ascii=False)
                 + ";\n")
    writer.write("index.js", MARZIPANO_JS)
    writer.write("index.html", MARZIPANO_PAGE.format(title=html.escape(world.title)))
    for name in ("marzipano.js", "LICENSE.txt"):
        writer.write(f"vendor/{name}", resource(f"vendor/marzipano/{name}").read_bytes())
