"""Bringing tours in: Pannellum configs and pages, Unroll web bundles, Marzipano data.js,
GPano JPEGs. Everything is untrusted input.

- Zip archives are extracted into a fresh temporary folder with caps on the number of
  entries, per-entry and total uncompressed bytes (counted while streaming, not taken
  from the headers) and the compression ratio; absolute names, `..`, drive letters,
  backslash tricks, symlinks and duplicates are refused. The folder is removed after.
- Images go through `editor.images` (header size check before decoding).
- Pannellum pages contain JavaScript, not JSON: the object literal passed to
  `pannellum.viewer(...)` (or assigned to the variable passed) is cut out with a small
  scanner that respects strings and comments, then parsed with json5 (comments,
  trailing commas, single quotes, unquoted keys). NaN and Infinity are refused.
- The result is a `World` in memory; nothing is written until the caller saves it.

Grid cells and positions are inferred from hotspot yaws by a breadth-first walk from
the first scene: N/E/S/W (yaw 0/90/180/270, ±20°) step onto the grid, other
directions are placed off-grid at their yaw.
"""

from __future__ import annotations

import base64
import math
import re
import shutil
import stat
import tempfile
import zipfile
from collections import deque
from pathlib import Path, PurePosixPath

import cv2
import numpy as np

from . import PIXEL_LIMIT, gpano, images
from .model import CARDINALS, ImageRef, Lineage, Scene, World, WorldError, check_scene_id, offset

MAX_ENTRIES = 20_000
MAX_ENTRY_BYTES = 512 * 2**20
MAX_TOTAL_BYTES = 4 * 2**30
MAX_RATIO = 200
MAX_TEXT_BYTES = 32 * 2**20
DEFAULT_STEP = 0.35
CARDINAL_TOLERANCE = 20.0


class TourImportError(ValueError):
    """A tour that cannot be imported; the message names the file and the problem."""


# -- safe zip extraction ---------------------------------------------------------------------
def _safe_member(name: str) -> PurePosixPath:
    if not name or "\x00" in name:
        raise TourImportError(f"zip member {name!r}: empty or NUL in name")
    if "\\" in name:
        raise TourImportError(f"zip member {name!r}: backslashes in names are refused")
    if re.match(r"^[A-Za-z]:", name) or name.startswith("/"):
        raise TourImportError(f"zip member {name!r}: absolute paths are refused")
    path = PurePosixPath(name)
    if any(part == ".." for part in path.parts):
        raise TourImportError(f"zip member {name!r}: '..' in paths is refused")
    return path


def safe_extract(archive: Path, dest: Path) -> None:
    """Extract `archive` into the empty folder `dest`, or raise TourImportError."""
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise TourImportError(f"{archive}: not a readable zip archive ({exc})") from None
    with zf:
        infos = zf.infolist()
        if len(infos) > MAX_ENTRIES:
            raise TourImportError(f"{archive}: {len(infos)} entries, more than {MAX_ENTRIES}")
        seen, total = set(), 0
        for info in infos:
            rel = _safe_member(info.filename)
            mode = info.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise TourImportError(f"{archive}: member {info.filename!r} is a symlink")
            key = str(rel).rstrip("/").lower()
            if key in seen:
                raise TourImportError(f"{archive}: member {info.filename!r} appears twice")
            seen.add(key)
            if info.is_dir():
                (dest / rel).mkdir(parents=True, exist_ok=True)
                continue
            if info.file_size > MAX_ENTRY_BYTES:
                raise TourImportError(f"{archive}: member {info.filename!r} is "
                                      f"{info.file_size} bytes, above the limit")
            if info.compress_size and info.file_size / info.compress_size > MAX_RATIO:
                raise TourImportError(f"{archive}: member {info.filename!r} compresses "
                                      f"{info.file_size / info.compress_size:.0f}:1 "
                                      "(a zip bomb?)")
            target = dest / rel
            if dest.resolve() not in target.resolve().parents:
                raise TourImportError(f"{archive}: member {info.filename!r} leaves the folder")
            target.parent.mkdir(parents=True, exist_ok=True)
            written = 0
            try:
                with zf.open(info) as src, open(target, "wb") as out:
                    while True:
                        chunk = src.read(1 << 20)
                        if not chunk:
                            break
                        written += len(chunk)
                        total += len(chunk)
                        # Count what actually comes out: headers can lie.
                        if written > max(info.file_size, 0) or written > MAX_ENTRY_BYTES:
                            raise TourImportError(f"{archive}: member {info.filename!r} "
                                                  "expands past its declared size")
                        if total > MAX_TOTAL_BYTES:
                            raise TourImportError(f"{archive}: more than "
                                                  f"{MAX_TOTAL_BYTES >> 20} MiB uncompressed")
                        out.write(chunk)
            except (zipfile.BadZipFile, OSError, EOFError) as exc:
                raise TourImportError(f"{archive}: member {info.filename!r} is damaged "
                                      f"({exc})") from None


# -- JavaScript object literals --------------------------------------------------------------
def _skip_string_or_comment(text: str, i: int) -> int:
    """If a string or comment starts at i, the index just past it; else i."""
    c = text[i]
    if c in "'\"`":
        j = i + 1
        while j < len(text):
            if text[j] == "\\":
                j += 2
                continue
            if text[j] == c:
                return j + 1
            j += 1
        raise TourImportError("unterminated string in the page's script")
    if text.startswith("//", i):
        j = text.find("\n", i)
        return len(text) if j < 0 else j
    if text.startswith("/*", i):
        j = text.find("*/", i + 2)
        if j < 0:
            raise TourImportError("unterminated comment in the page's script")
        return j + 2
    return i


def _code(text: str, i: int = 0):
    """Indices of code characters from i on: string literals and comments are skipped."""
    while i < len(text):
        j = _skip_string_or_comment(text, i)
        if j != i:
            i = j
            continue
        yield i
        i += 1


def _scan(text: str, i: int, stop_at_comma: bool) -> int:
    """The index of the bracket that closes the one at i, or (stop_at_comma) of the
    first comma at depth 0, walking code only."""
    depth = 0
    for k in _code(text, i):
        c = text[k]
        if c in "{[(":
            depth += 1
        elif c in "}])":
            depth -= 1
            if depth == 0 and not stop_at_comma:
                return k
        elif c == "," and depth == 0 and stop_at_comma:
            return k
    raise TourImportError("unbalanced brackets in the page's script")


def balanced(text: str, start: int) -> str:
    """The bracketed expression starting at text[start] ('{' or '[')."""
    return text[start:_scan(text, start, False) + 1]


def parse_js_object(literal: str, what: str):
    import json5

    def no_constant(value):
        raise TourImportError(f"{what}: {value} is not allowed")
    try:
        data = json5.loads(literal, parse_constant=no_constant,
                           object_pairs_hook=lambda pairs: _unique(pairs, what))
    except TourImportError:
        raise
    except Exception as exc:  # noqa: BLE001 — json5 raises ValueError subclasses and others
        raise TourImportError(f"{what}: not a readable object literal ({exc})") from None
    _reject_non_finite(data, what)
    return data


def _unique(pairs, what):
    """An object without duplicate keys (JSON parsers silently keep the last one)."""
    out = {}
    for key, value in pairs:
        if key in out:
            raise TourImportError(f"{what}: the key {key!r} appears twice in one object")
        out[key] = value
    return out


def _reject_non_finite(value, what):
    if isinstance(value, float) and not math.isfinite(value):
        raise TourImportError(f"{what}: NaN or Infinity is not allowed")
    if isinstance(value, dict):
        for v in value.values():
            _reject_non_finite(v, what)
    elif isinstance(value, list):
        for v in value:
            _reject_non_finite(v, what)


def _code_matches(script: str, pattern: str):
    """Matches of `pattern` that start in code (not in a string literal or a comment)."""
    rx = re.compile(pattern)
    after = 0
    for k in _code(script):
        if k >= after:
            m = rx.match(script, k)
            if m:
                yield m
                after = m.end()


def _config_in_script(script: str, what: str):
    for m in _code_matches(script, r"pannellum\s*\.\s*viewer\s*\("):
        i = _scan(script, m.end(), True)  # skip the first argument (container id or element)
        rest = script[i + 1:]
        k = len(rest) - len(rest.lstrip())
        if rest[k:k + 1] == "{":
            return parse_js_object(balanced(rest, k), what)
        name = re.match(r"[A-Za-z_$][\w$]*", rest[k:])
        if name:
            for a in _code_matches(script, rf"\b{re.escape(name.group(0))}\s*=\s*{{"):
                return parse_js_object(balanced(script, a.end() - 1), what)
    return None


def pannellum_config_from_html(page: str, what: str):
    """The configuration object a page passes to pannellum.viewer(...)."""
    for block in re.finditer(r"<script(?![^>]*\bsrc=)[^>]*>(.*?)</script>", page, re.S | re.I):
        config = _config_in_script(block.group(1), what)
        if config is not None:
            return config
    # Pages that keep the configuration in a JSON block (as Unroll's own Pannellum export).
    for block in re.finditer(r'<script[^>]*type="application/json"[^>]*>(.*?)</script>', page,
                             re.S):
        text = block.group(1).strip()
        if text.startswith("{") and ('"scenes"' in text or '"panorama"' in text):
            return parse_js_object(text, what)
    raise TourImportError(f"{what}: no pannellum.viewer(...) configuration found")


# -- building the world ----------------------------------------------------------------------
def _read_text(path: Path) -> str:
    if path.stat().st_size > MAX_TEXT_BYTES:
        raise TourImportError(f"{path}: too large for a tour description")
    return path.read_text(encoding="utf-8", errors="replace")


def _inside(root: Path, rel: str, what: str) -> Path:
    if re.match(r"^[a-z][a-z0-9+.-]*://", rel, re.I) or rel.startswith("//"):
        raise TourImportError(f"{what}: {rel!r} is a remote address; Unroll imports offline "
                              "and cannot fetch it")
    path = (root / rel).resolve()
    if root.resolve() not in path.parents:
        raise TourImportError(f"{what}: {rel!r} points outside the tour's folder")
    if not path.is_file():
        raise TourImportError(f"{what}: the panorama {rel!r} is missing")
    return path


def _pano_from_bytes(data: bytes, what: str) -> np.ndarray:
    with tempfile.NamedTemporaryFile(suffix=".img") as f:
        f.write(data)
        f.flush()
        try:
            return load_gpano_image(Path(f.name))
        except images.ImageLoadError as exc:
            raise TourImportError(f"{what}: {str(exc).split(': ', 1)[-1]}") from None


def load_gpano_image(path: Path) -> np.ndarray:
    """A panorama file; a GPano-cropped JPEG is padded to its full 2:1 panorama."""
    info = None
    if path.suffix.lower() in (".jpg", ".jpeg") or path.read_bytes()[:2] == b"\xff\xd8":
        with open(path, "rb") as f:
            head = f.read(1 << 20)
        info = gpano.read(head)
    if info is None or not info.is_cropped:
        return images.load_panorama(path)
    fw, fh = info.full_width, info.full_height
    if fw * fh > PIXEL_LIMIT or fw < 2 or fh < 1:
        raise images.ImageLoadError(f"{path}: GPano says the full panorama is {fw}×{fh}, "
                                    "outside the limits")
    crop = images.load_tile(path)
    full = np.zeros((fh, fw, 3), np.uint8)
    top, left = max(0, info.top), info.left % fw
    rows = min(crop.shape[0], fh - top)
    cols = (left + np.arange(crop.shape[1])) % fw  # a crop may wrap past the seam
    full[top:top + rows][:, cols] = crop[:rows]
    if fw != 2 * fh:
        full = images.from_array(full, str(path))
    return full


class _Builder:
    """Collects scenes and hotspot links, then lays out the grid."""

    def __init__(self, title: str, what: str):
        self.what = what
        self.world = World(title)
        self.hotspots: list[tuple[str, str, float, float | None]] = []

    def add(self, sid: str, title: str, pano: np.ndarray, source: str, prompt: str = ""):
        try:
            check_scene_id(sid)
        except WorldError as exc:
            raise TourImportError(f"{self.what}: {exc}") from None
        if sid in self.world.scenes:
            raise TourImportError(f"{self.what}: scene {sid!r} appears twice")
        scene = Scene(sid, title or sid, (0.0, 0.0), None, prompt, Lineage(source=source),
                      ImageRef(pano), ImageRef(images.thumbnail(pano)))
        self.world.scenes[sid] = scene

    def link(self, a: str, b: str, yaw: float, distance: float | None = None):
        self.hotspots.append((a, b, yaw % 360.0, distance))

    def finish(self, first: str | None) -> World:
        w = self.world
        if not w.scenes:
            raise TourImportError("the tour has no scenes")
        first = first if first in w.scenes else next(iter(w.scenes))
        layout(w, first, self.hotspots)
        for a, b, yaw, dist in self.hotspots:
            if a in w.scenes and b in w.scenes and a != b:
                w.add_link(a, b, yaw, dist if dist is not None else
                           math.dist(w.scenes[a].position, w.scenes[b].position) or DEFAULT_STEP)
        w.start = first
        return w


def layout(world: World, first: str, hotspots) -> None:
    """Cells and positions by a breadth-first walk from `first` along the hotspots."""
    out = {}
    for a, b, yaw, dist in hotspots:
        out.setdefault(a, []).append((b, yaw, dist))
    placed = {first: ((0.0, 0.0), (0, 0))}
    taken = {(0, 0)}
    queue = deque([first])
    while queue:
        sid = queue.popleft()
        pos, cell = placed[sid]
        for target, yaw, dist in out.get(sid, []):
            if target in placed or target not in world.scenes:
                continue
            step = dist if dist is not None else DEFAULT_STEP
            new_cell = None
            if cell is not None:
                for cyaw, (dc, dr) in CARDINALS.items():
                    if abs((yaw - cyaw + 180) % 360 - 180) <= CARDINAL_TOLERANCE:
                        c = (cell[0] + dc, cell[1] + dr)
                        if c not in taken:
                            new_cell = c
            placed[target] = (offset(pos, yaw, step), new_cell)
            if new_cell is not None:
                taken.add(new_cell)
            queue.append(target)
    # Scenes no hotspot reaches go below the grid, in a row.
    row = max((c[1] for c in taken), default=0) + 2
    col = 0
    for sid in world.scenes:
        if sid not in placed:
            while (col, row) in taken:
                col += 1
            placed[sid] = ((0.0, -DEFAULT_STEP * (row + col)), (col, row))
            taken.add((col, row))
    for sid, (pos, cell) in placed.items():
        s = world.scenes[sid]
        s.position, s.cell = (float(pos[0]), float(pos[1])), cell


# -- formats ---------------------------------------------------------------------------------
def from_pannellum(config: dict, root: Path, what: str) -> World:
    if not isinstance(config, dict):
        raise TourImportError(f"{what}: the configuration is not an object")
    default = config.get("default") or {}
    scenes = config.get("scenes")
    if not isinstance(scenes, dict):  # a single-scene configuration
        scenes = {"scene": {**default, **{k: v for k, v in config.items() if k != "default"}}}
    b = _Builder(str(default.get("title") or config.get("title") or root.name or "Imported"), what)
    for sid, sc in scenes.items():
        if not isinstance(sc, dict):
            raise TourImportError(f"{what}: scene {sid!r} is not an object")
        kind = sc.get("type", default.get("type", "equirectangular"))
        if kind != "equirectangular":
            raise TourImportError(f"{what}: scene {sid!r} is {kind!r}; only equirectangular "
                                  "panoramas can be imported")
        rel = sc.get("panorama")
        if not isinstance(rel, str):
            raise TourImportError(f"{what}: scene {sid!r} has no panorama")
        base = str(sc.get("basePath", default.get("basePath", "")) or "")
        path = _inside(root, base.rstrip("/") + "/" + rel if base else rel, what)
        try:
            pano = load_gpano_image(path)
        except images.ImageLoadError as exc:
            raise TourImportError(f"{what}: scene {sid!r}: {exc}") from None
        north = float(sc.get("northOffset", default.get("northOffset", 0)) or 0)
        if north:
            # Our scenes share one heading: put north at the image centre.
            pano = np.roll(pano, int(round(north / 360 * pano.shape[1])), axis=1)
        b.add(str(sid), str(sc.get("title") or sid), pano, f"import:pannellum:{path.name}")
        for hs in sc.get("hotSpots") or []:
            if isinstance(hs, dict) and hs.get("type") == "scene" and "sceneId" in hs:
                b.link(str(sid), str(hs["sceneId"]), float(hs.get("yaw", 0)) + north)
    return b.finish(str(default.get("firstScene") or next(iter(scenes), "")))


def from_unroll_bundle(root: Path, page: str, what: str) -> World:
    m = re.search(r'<script id="unroll-world" type="application/json">(.*?)</script>', page,
                  re.S)
    if not m:
        raise TourImportError(f"{what}: the page holds no Unroll world data")
    data = parse_js_object(m.group(1), what)
    b = _Builder(str(data.get("title", "Imported")), what)
    b.world.prompt = str(data.get("prompt", ""))
    b.world.camera_height = float(data.get("camera_height", 0.3))
    for sc in data.get("scenes", []):
        level = max(sc["levels"], key=lambda l: l["width"])
        script = _read_text(_inside(root, level["file"], what))
        uri = re.search(r'"data:image/jpeg;base64,([A-Za-z0-9+/=]+)"', script)
        if not uri:
            raise TourImportError(f"{what}: {level['file']} holds no image")
        pano = _pano_from_bytes(base64.b64decode(uri.group(1)), f"{what}: scene {sc['id']}")
        b.add(str(sc["id"]), str(sc.get("title", sc["id"])), pano, "import:unroll-web",
              str(sc.get("prompt", "")))
        scene = b.world.scenes[str(sc["id"])]
        scene.position = tuple(float(v) for v in sc.get("position", (0, 0)))
        scene.cell = tuple(sc["cell"]) if sc.get("cell") else None
    world = b.world
    for l in data.get("links", []):
        if l["from"] in world.scenes and l["to"] in world.scenes:
            world.add_link(l["from"], l["to"], float(l["yaw"]), float(l["distance"]))
    world.start = data.get("start") if data.get("start") in world.scenes else \
        next(iter(world.scenes))
    if not world.scenes:
        raise TourImportError(f"{what}: the bundle has no scenes")
    return world


def _marzipano_cube(root: Path, scene: dict, what: str) -> np.ndarray | None:
    """The panorama of a Marzipano Tool scene, from its largest level of cube tiles."""
    from .cubemap import FACES, equirect_from_faces
    levels = scene.get("levels") or []
    base = root / "tiles" / str(scene.get("id"))
    if not levels or not base.is_dir():
        return None
    z = max(range(len(levels)), key=lambda i: int(levels[i].get("size", 0)))
    size, tile = int(levels[z]["size"]), int(levels[z].get("tileSize", levels[z]["size"]))
    if not (0 < tile <= size <= 16384) or size % tile:
        raise TourImportError(f"{what}: scene {scene.get('id')!r} has an unusable level "
                              f"{levels[z]}")
    faces = {}
    for f in FACES:
        face = np.zeros((size, size, 3), np.uint8)
        for y in range(size // tile):
            for x in range(size // tile):
                rel = f"tiles/{scene['id']}/{z}/{f}/{y}/{x}.jpg"
                try:
                    img = images.load_tile(_inside(root, rel, what))
                except images.ImageLoadError as exc:
                    raise TourImportError(f"{what}: {exc}") from None
                if img.shape[:2] != (tile, tile):
                    img = cv2.resize(img, (tile, tile), interpolation=cv2.INTER_AREA)
                face[y * tile:(y + 1) * tile, x * tile:(x + 1) * tile] = img
        faces[f] = face
    return equirect_from_faces(faces, 4 * size)


def from_marzipano(data_js: str, root: Path, what: str) -> World:
    m = re.search(r"APP_DATA\s*=\s*{", data_js)
    if not m:
        raise TourImportError(f"{what}: no APP_DATA = {{...}} found")
    data = parse_js_object(balanced(data_js, m.end() - 1), what)
    b = _Builder(str(data.get("name") or root.name or "Imported"), what)
    for sc in data.get("scenes", []):
        sid = str(sc.get("id"))
        pano = _marzipano_cube(root, sc, what)
        if pano is None:
            rel = sc.get("equirect") or f"images/{sid}.jpg"
            if not (root / rel).is_file():
                raise TourImportError(f"{what}: scene {sid!r} has neither cube tiles "
                                      f"(tiles/{sid}/…) nor an equirectangular image ({rel})")
            try:
                pano = load_gpano_image(_inside(root, rel, what))
            except images.ImageLoadError as exc:
                raise TourImportError(f"{what}: scene {sid!r}: {exc}") from None
        b.add(sid, str(sc.get("name") or sid), pano, "import:marzipano")
        for h in sc.get("linkHotspots", []):
            b.link(sid, str(h["target"]), math.degrees(float(h["yaw"])))
    first = data["scenes"][0]["id"] if data.get("scenes") else None
    return b.finish(first)


def from_jpegs(paths: list[Path]) -> World:
    b = _Builder(paths[0].stem if len(paths) == 1 else "Imported panoramas", str(paths[0]))
    for n, p in enumerate(paths):
        try:
            pano = load_gpano_image(p)
        except images.ImageLoadError as exc:
            raise TourImportError(str(exc)) from None
        b.add(f"s{n + 1}", p.stem, pano, f"import:{p.name}")
    return b.finish("s1")


def _from_folder(root: Path, what: str) -> World:
    index = root / "index.html"
    if index.is_file():
        page = _read_text(index)
        if 'id="unroll-world"' in page:
            return from_unroll_bundle(root, page, what)
        if "pannellum" in page and "viewer" in page:
            try:
                return from_pannellum(pannellum_config_from_html(page, str(index)), root, what)
            except TourImportError:
                if not (root / "tour.json").is_file():
                    raise
    if (root / "tour.json").is_file():
        return from_pannellum(parse_js_object(_read_text(root / "tour.json"), what), root, what)
    if (root / "data.js").is_file():
        return from_marzipano(_read_text(root / "data.js"), root, what)
    inner = [p for p in root.iterdir() if p.is_dir()]
    if len(inner) == 1 and not any(p.is_file() for p in root.iterdir()):
        return _from_folder(inner[0], what)  # a zip with one top folder
    raise TourImportError(f"{what}: no tour found (expected an Unroll index.html, a Pannellum "
                          "tour.json or page, or a Marzipano data.js)")


def import_tour(source) -> World:
    """A World from a tour file or folder (or a list of GPano JPEGs)."""
    if isinstance(source, (list, tuple)):
        paths = [Path(p) for p in source]
        for p in paths:
            if not p.is_file():
                raise TourImportError(f"{p}: no such file")
        return from_jpegs(paths)
    path = Path(source)
    what = str(path)
    if not path.exists():
        raise TourImportError(f"{path}: no such file or folder")
    if path.is_dir():
        return _from_folder(path, what)
    suffix = path.suffix.lower()
    if suffix == ".zip":
        tmp = Path(tempfile.mkdtemp(prefix="unroll-import-"))
        try:
            safe_extract(path, tmp)
            return _from_folder(tmp, what)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    if suffix == ".json":
        return from_pannellum(parse_js_object(_read_text(path), what), path.parent, what)
    if suffix in (".html", ".htm"):
        page = _read_text(path)
        if 'id="unroll-world"' in page:
            return from_unroll_bundle(path.parent, page, what)
        return from_pannellum(pannellum_config_from_html(page, what), path.parent, what)
    if suffix == ".js":
        return from_marzipano(_read_text(path), path.parent, what)
    if suffix in (".jpg", ".jpeg", ".png", ".webp", ".tif", ".tiff"):
        return from_jpegs([path])
    raise TourImportError(f"{path}: not a tour Unroll knows (.json, .html, .js, .zip, a "
                          "folder, or panorama images)")
