"""The world document: one SQLite file, `NAME.world`.

SQLite as an application file format: a save is one transaction with the
rollback journal (synchronous=FULL), so a crash or kill -9 at any moment leaves
the old world or the new one. Saves are incremental: only scenes and images
that changed since the last save are written. A new file (first save, Save As)
is built next to the target under a temporary name and renamed over it.

Reading parses rows into plain records per schema version, validates them, and
only then builds the model; images stay in the file until something asks for
them. Opening never writes: a file that is not a world, is damaged or comes
from a newer Unroll raises WorldFileError naming the file and the problem.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sqlite3
import threading
import time
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from . import depth, images, spacing
from .outputs import check_output
from ..warp import DEFAULT_CAMERA_HEIGHT, camera_height_problem
from ..base.errors import WorldFileError
from .world_lock import WorldLock, WorldLockedError, lock_timeout  # noqa: F401  (its home)
from .model import (IMAGE_KINDS, MAX_CELL, ImageRef, Lineage, Link, Scene, World, WorldError,
                    check_place, check_scene_id, grid_spacing_problem)

SCHEMA_VERSION = 2
APPLICATION_ID = 0x556E526C  # "UnRl" in the SQLite header, so `file` and we can tell
SCHEMA_V1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE scenes (
    id TEXT PRIMARY KEY, ord INTEGER NOT NULL, title TEXT NOT NULL, prompt TEXT NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, col INTEGER, row INTEGER,
    width INTEGER NOT NULL, height INTEGER NOT NULL, lineage TEXT NOT NULL);
CREATE TABLE images (
    scene TEXT NOT NULL, kind TEXT NOT NULL, format TEXT NOT NULL,
    width INTEGER NOT NULL, height INTEGER NOT NULL, data BLOB NOT NULL,
    PRIMARY KEY (scene, kind));
CREATE TABLE links (
    source TEXT NOT NULL, target TEXT NOT NULL, yaw REAL NOT NULL, distance REAL NOT NULL,
    PRIMARY KEY (source, target));
"""
# Each entry upgrades a file from version k to k + 1 inside the saving transaction (new
# files are made as version 1 and upgraded the same way, so the path is always exercised).
MIGRATIONS: dict[int, list[str]] = {
    1: ["ALTER TABLE scenes ADD COLUMN depth_origin TEXT"],   # 2: per-scene depth
}
MAX_TEXT = 1 << 20
PANORAMA_QUALITY = 95  # JPEG quality of generated panoramas in a world file


class WorldFileDamage(WorldFileError):
    """What a reader found wrong in a world file's rows, before it knows the file's name:
    opening reports it as "the world file is damaged (…)". Only the checks of what the
    file holds raise it, so an error of Unroll's own code is never called damage."""

    def __init__(self, problem: str):
        Exception.__init__(self, problem)
        self.path, self.problem = None, problem  # type: ignore[assignment]


def _take_lock(path: Path, program: str | None, timeout: float | None) -> WorldLock:
    """The world's writer lock, or WorldLockedError naming who holds it (LockFileError when
    the lock file is not a plain file, OSError when the folder cannot hold one)."""
    return WorldLock(path, program).acquire(lock_timeout() if timeout is None else timeout)


@contextlib.contextmanager
def _released_on_failure(lock: WorldLock | None):
    """Keep `lock` if the block succeeds (the document holds it), release it if it fails."""
    try:
        yield
    except BaseException:
        if lock:
            lock.release()
        raise


@dataclass(frozen=True)
class SceneRecord:
    id: str
    title: str
    prompt: str
    position: tuple[float, float]
    cell: tuple[int, int] | None
    size: tuple[int, int]
    lineage: Lineage
    depth_origin: str | None = None


def _strict_json(text: str):
    def no_constants(name):
        raise ValueError(f"{name} is not allowed")
    return json.loads(text, parse_constant=no_constants)


def _finite(value, what) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise WorldFileDamage(f"{what} is not a finite number")
    return float(value)


def _cell_index(value, what) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or abs(value) > MAX_CELL:
        raise WorldFileDamage(f"grid {what} {value!r} is not a whole number within ±{MAX_CELL}")
    return value


def _size(value, what) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 65536:
        raise WorldFileDamage(f"{what} {value!r} is not an image size")
    return value


LINEAGE_TYPES = {"parent": str, "proxy": str, "backend": str, "source": str, "seed": int,
                 "yaw": float, "step": float, "camera_height": float, "seconds": float}


def _lineage(text, sid) -> Lineage:
    """A scene's lineage: strict JSON, every known field of its type (or null)."""
    try:
        data = _strict_json(_text(text, f"lineage of {sid}"))
    except RecursionError:
        raise WorldFileDamage(f"lineage of {sid} is nested too deeply") from None
    except (ValueError, WorldFileDamage) as exc:  # JSONDecodeError too
        raise WorldFileDamage(f"lineage of {sid}: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("settings", {}), (dict, type(None))):
        raise WorldFileDamage(f"lineage of {sid} is not an object")
    for key, kind in LINEAGE_TYPES.items():
        value = data.get(key)
        if value is None:
            continue
        if kind is float:
            data[key] = _finite(value, f"lineage {key} of {sid}")
        elif isinstance(value, bool) or not isinstance(value, kind):
            raise WorldFileDamage(f"lineage {key} of {sid} is not a {kind.__name__}")
    if not _all_finite(data.get("settings")):  # JSON reads 1e999 as inf: it could not be saved
        raise WorldFileDamage(f"lineage settings of {sid} hold a number that is not finite")
    data["sources"] = _lineage_sources(data.get("sources"), sid)
    data["depth_check"] = _depth_check(data.get("depth_check"), sid)
    return Lineage.from_dict(data)


DEPTH_CHECK_NUMBERS = ("scale", "shift", "disagreement_before", "disagreement")


def _depth_check(value, sid) -> dict:
    """How estimated depth was aligned (ops.world_depth): the model's name, the reference
    scenes' ids, and finite numbers (or null); nothing else."""
    if value is None:
        return {}
    what = f"lineage depth_check of {sid}"
    if not isinstance(value, dict) or set(value) - {"model", "references",
                                                    *DEPTH_CHECK_NUMBERS}:
        raise WorldFileDamage(f"{what} is not an object of model, references, "
                              f"{', '.join(DEPTH_CHECK_NUMBERS)}")
    out: dict = {"model": _text(value.get("model", ""), what)}
    refs = value.get("references", [])
    if not isinstance(refs, list) or len(refs) > MAX_SOURCES:
        raise WorldFileDamage(f"{what}: references is not a list of at most {MAX_SOURCES}")
    out["references"] = [_text(r, what) for r in refs]
    for key in DEPTH_CHECK_NUMBERS:
        out[key] = None if value.get(key) is None else _finite(value[key], what)
    return out


def _all_finite(value) -> bool:
    """No float in parsed JSON is infinite (a list, not recursion: it may nest deeply)."""
    todo = [value]
    while todo:
        item = todo.pop()
        if isinstance(item, float) and not math.isfinite(item):
            return False
        if isinstance(item, dict):
            todo += item.values()
        elif isinstance(item, list):
            todo += item
    return True


MAX_SOURCES = 64


def _lineage_sources(value, sid) -> list:
    """A fused spawn's sources: a short list of {"id": text, "geometry": text, "share":
    0..1}, nothing else."""
    if value is None:
        return []
    what = f"lineage sources of {sid}"
    if not isinstance(value, list) or len(value) > MAX_SOURCES:
        raise WorldFileDamage(f"{what} is not a list of at most {MAX_SOURCES} entries")
    out = []
    for entry in value:
        if not isinstance(entry, dict) or set(entry) != {"id", "geometry", "share"}:
            raise WorldFileDamage(f"{what}: each entry has exactly id, geometry and share")
        share = _finite(entry["share"], what)
        if not 0.0 <= share <= 1.0:
            raise WorldFileDamage(f"{what}: share {share} is not in 0..1")
        out.append({"id": _text(entry["id"], what), "geometry": _text(entry["geometry"], what),
                    "share": share})
    return out


def _text(value, what) -> str:
    if not isinstance(value, str) or len(value) > MAX_TEXT:
        raise WorldFileDamage(f"{what} is not text")
    return value


def _scene_id(value) -> str:
    try:  # the model's own rule, as for every other way in
        return check_scene_id(_text(value, "scene id"))
    except WorldError as exc:
        raise WorldFileDamage(str(exc)) from None


def _grid_spacing(value: str) -> float | None:
    """The stored spacing ("" while the world has none)."""
    if value == "":
        return None
    try:
        spacing = float(value)
    except ValueError:
        raise WorldFileDamage(f"grid spacing {value[:20]!r} is not a number") from None
    if problem := grid_spacing_problem(spacing):
        raise WorldFileDamage(problem)
    return spacing


def _camera_height(value) -> float:
    try:
        height = _finite(float(value), "camera height")
    except ValueError as exc:  # text that is no number
        raise WorldFileDamage(str(exc)) from None
    if problem := camera_height_problem(height):
        raise WorldFileDamage(problem)
    return height


def _connect(path: Path, mode: str) -> sqlite3.Connection:
    # as_uri percent-encodes the path: a raw `#`, `?` or `%` in a `file:` URI would end the
    # name early or be decoded, and so open (or create) another file.
    uri = f"{path.resolve().as_uri()}?mode={mode}"
    conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False,
                           timeout=10)
    conn.execute("PRAGMA synchronous = FULL")  # a per-connection setting; writes nothing
    # SQL stored in a file (a CHECK, DEFAULT or index expression) may call only harmless
    # functions; triggers and views are refused outright when the file is read.
    conn.execute("PRAGMA trusted_schema = OFF")
    return conn


def _foreign_code(conn: sqlite3.Connection) -> list[str]:
    """The triggers and views in a file: Unroll writes none, and a trigger would run on our
    next save (deleting scenes, say), so a world holding one is refused, not opened."""
    return [f"{kind} {name!r}" for kind, name in conn.execute(
        "SELECT type, name FROM sqlite_master WHERE type IN ('trigger', 'view') ORDER BY name")]


def file_version(path) -> int | None:
    """SQLite's file change counter (header bytes 24–27): it grows with every committed
    write, by any program, so it tells whether a file changed since it was last seen."""
    try:
        with open(path, "rb") as f:
            header = f.read(28)
    except OSError:
        return None
    if len(header) < 28 or not header.startswith(b"SQLite format 3\x00"):
        return None
    return int.from_bytes(header[24:28], "big")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class Document:
    """An open world file and what was last saved to it."""

    def __init__(self, path: Path, conn: sqlite3.Connection):
        self.path = Path(path)
        self._conn = conn
        self._lock = threading.RLock()
        self._saved_rows: dict[str, tuple] = {}
        self._saved_tokens: dict[tuple[str, str], int] = {}
        self._saved_links: dict | None = None
        self._saved_meta: dict | None = None
        self._lazy: dict[tuple[str, str], weakref.ref] = {}
        self._thumbnails: dict[str, tuple[int, ImageRef]] = {}  # for scenes made without
        self._lineages = LineageTexts()
        self.lock: WorldLock | None = None
        self.locking = False  # hold the writer lock of whatever file this document is on
        self.program: str | None = None
        self.read_only = False
        self._data_version: int | None = None
        self.version: int | None = None  # file_version when we last read or wrote it
        # Scenes an old world's one grid spacing took off the grid as it opened (said once).
        self.left_grid: list[str] = []

    def _track_writes(self) -> None:
        """Remember SQLite's data_version: it changes when another connection commits, so a
        save can tell that someone else wrote the file since we read it (no lost update)."""
        self._data_version = self._conn.execute("PRAGMA data_version").fetchone()[0]
        self.version = file_version(self.path)

    # -- opening -----------------------------------------------------------------------------
    @classmethod
    def open(cls, path, lock: bool = False, read_only: bool = False, program: str | None = None,
             timeout: float | None = None) -> tuple[World, "Document"]:
        """Read a world file. With `lock`, hold its writer lock until close (waiting up to
        `timeout` seconds for another writer, then WorldLockedError); a folder where no
        lock file can be made opens read-only. `read_only` never writes the file."""
        path = Path(path)
        if not path.is_file():
            raise WorldFileError(path, "no such file" if not path.exists() else
                                 "not a regular file")
        held = None
        read_only = read_only or not os.access(path, os.W_OK)
        if lock and not read_only:
            try:
                held = _take_lock(path, program, timeout)
            except OSError:
                read_only = True  # no lock file here (a read-only folder): nobody can save
        with _released_on_failure(held):
            world, doc = cls._open(path, read_only)
        doc.lock, doc.locking, doc.program = held, lock, program
        return world, doc

    @classmethod
    def _open(cls, path: Path, read_only: bool) -> tuple[World, "Document"]:
        try:
            conn = _connect(path, "ro" if read_only else "rw")
        except sqlite3.DatabaseError as exc:
            raise WorldFileError(path, f"not an Unroll world ({exc})") from None
        except sqlite3.Error as exc:
            raise WorldFileError(path, f"cannot open ({exc})") from None
        doc = cls(path, conn)
        try:
            # One read transaction for the rows and the data_version baseline, so a commit
            # by another program can never fall between them unseen.
            conn.execute("BEGIN")
            try:
                world = doc._read()
                doc._track_writes()
            finally:
                conn.execute("COMMIT")
        except (WorldFileDamage, sqlite3.Error) as exc:
            # Only what the file holds is damage: any other error is Unroll's, and propagates.
            conn.close()
            raise WorldFileError(path, f"the world file is damaged ({exc})") from None
        except BaseException:
            conn.close()
            raise
        doc.read_only = read_only
        return world, doc

    def _read(self) -> World:
        conn = self._conn
        try:
            app_id = conn.execute("PRAGMA application_id").fetchone()[0]
            version = conn.execute("PRAGMA user_version").fetchone()[0]
        except sqlite3.DatabaseError as exc:
            raise WorldFileError(self.path, f"not an Unroll world ({exc})") from None
        if app_id != APPLICATION_ID:
            raise WorldFileError(self.path, "not an Unroll world (an SQLite file of another kind)"
                                 if app_id or self._has_tables() else "not an Unroll world")
        if foreign := _foreign_code(conn):
            raise WorldFileError(self.path, "holds SQL that Unroll did not write ("
                                 + ", ".join(foreign[:3]) + (", …" if len(foreign) > 3 else "")
                                 + "); it is not opened, so that code never runs")
        if version > SCHEMA_VERSION:
            raise WorldFileError(self.path, f"made by a newer Unroll (file format {version}, "
                                 f"this version reads up to {SCHEMA_VERSION})")
        if version < 1:
            raise WorldFileError(self.path, f"unknown file format version {version}")
        readers = {1: lambda: self._read_rows(False), 2: lambda: self._read_rows(True)}
        meta, scenes, links = readers[version]()
        self._schema_version = version
        height = _camera_height(meta.get("camera_height", DEFAULT_CAMERA_HEIGHT))
        world = World(_text(meta.get("title", "Untitled world"), "title"),
                      _text(meta.get("prompt", ""), "prompt"), height)
        world.lossless = meta.get("lossless") == "1"
        world.grid_spacing = _grid_spacing(meta.get("grid_spacing", ""))
        for rec in scenes:
            scene = Scene(rec.id, rec.title, rec.position, rec.cell, rec.prompt, rec.lineage,
                          depth_origin=rec.depth_origin)
            for kind, fmt, w, h in self._image_index(rec.id):
                shape = (h, w) if kind in MAP_DECODERS else (h, w, 3)
                setattr(scene, kind, self._lazy_ref(rec.id, kind, shape))
            world.scenes[rec.id] = scene
        for source, target, yaw, distance in links:
            if source not in world.scenes or target not in world.scenes:
                raise WorldFileDamage(f"link {source} → {target} names a missing scene")
            world.links[(source, target)] = Link(source, target, yaw, distance)
        start = meta.get("start")
        world.start = start if start in world.scenes else next(iter(world.scenes), None)
        self._remember(world)
        if "grid_spacing" not in meta:
            # Saved before worlds had one spacing: settled now, in memory, so the world
            # reads as changed and the next save keeps it.
            self.left_grid = spacing.settle_grid(world)
        return world

    def _has_tables(self) -> bool:
        return bool(self._conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0])

    def _read_rows(self, with_depth: bool):
        """Meta, scene records and links of a version 1 (no depth) or 2 file."""
        conn = self._conn
        meta = {}
        for key, value in conn.execute("SELECT key, value FROM meta"):
            meta[_text(key, "meta key")] = _text(value, f"meta {key}")
        scenes: list[SceneRecord] = []
        cells: dict[tuple[int, int], str] = {}
        rows = conn.execute("SELECT id, title, prompt, x, y, col, row, width, height, lineage, "
                            + ("depth_origin" if with_depth else "NULL") +
                            " FROM scenes ORDER BY ord")
        for sid, title, prompt, x, y, col, row, w, h, lineage, origin in rows:
            sid = _scene_id(sid)
            cell = None
            if col is not None and row is not None:
                cell = (_cell_index(col, "column"), _cell_index(row, "row"))
            if cell is not None and cell in cells:
                raise WorldFileDamage(f"scenes {cells[cell]} and {sid} are both in cell {cell}")
            if cell is not None:
                cells[cell] = sid
            if origin is not None and origin not in depth.ORIGINS:
                raise WorldFileDamage(f"scene {sid}: depth origin {origin!r} is not one of "
                                 f"{', '.join(depth.ORIGINS)}")
            try:  # the model's own limits on places, as for every other way in
                position, cell = check_place((_finite(x, "x"), _finite(y, "y")), cell)
            except WorldError as exc:
                raise WorldFileDamage(f"scene {sid}: {exc}") from None
            scenes.append(SceneRecord(sid, _text(title, "title"), _text(prompt, "prompt"),
                                      position, cell,
                                      (_size(w, "width"), _size(h, "height")),
                                      _lineage(lineage, sid), origin))
        links = []
        for a, b, yaw, d in conn.execute("SELECT source, target, yaw, distance FROM links"):
            a, b = _text(a, "link"), _text(b, "link")
            if a == b:
                raise WorldFileDamage(f"scene {a} links to itself")
            distance = _finite(d, "distance")
            if distance < 0:
                raise WorldFileDamage(f"link {a} → {b} has a negative distance")
            links.append((a, b, _finite(yaw, "yaw"), distance))
        return meta, scenes, links

    def _image_index(self, scene_id: str):
        return [(k, f, w, h) for k, f, w, h in self._conn.execute(
            "SELECT kind, format, width, height FROM images WHERE scene = ?", (scene_id,))
            if k in IMAGE_KINDS]

    def _lazy_ref(self, scene_id: str, kind: str, shape) -> ImageRef:
        ref = ImageRef(loader=lambda: self.read_image(scene_id, kind), shape=shape)
        self._lazy[(scene_id, kind)] = weakref.ref(ref)
        return ref

    def read_image(self, scene_id: str, kind: str) -> np.ndarray:
        with self._lock:
            row = self._conn.execute("SELECT format, data FROM images WHERE scene = ? AND kind = ?",
                                     (scene_id, kind)).fetchone()
        if row is None:
            raise WorldFileError(self.path, f"scene {scene_id}: its {kind} image is missing")
        return _decode_blob(self.path, scene_id, kind, row[1],
                            self._expected_shape(scene_id, kind))

    def _expected_shape(self, scene_id: str, kind: str) -> tuple[int, int] | None:
        """Panoramas, distorted panoramas and stretch maps have the scene's size."""
        if kind == "thumbnail":
            return None
        with self._lock:
            row = self._conn.execute("SELECT width, height FROM scenes WHERE id = ?",
                                     (scene_id,)).fetchone()
        return (row[1], row[0]) if row and row[0] else None

    # -- saving ------------------------------------------------------------------------------
    def _remember(self, world: World, rows: dict | None = None,
                  images: dict | None = None) -> None:
        """Record the world as saved (after reading or a committed save; `rows` and
        `images`: the save's own, so a big world's are not made twice)."""
        self._saved_rows = rows if rows is not None else self._rows(world)
        if images is None:
            images = _images_of(world, self._thumbnails)
        self._saved_tokens = {key: ref.token for key, ref in images.items()}
        self._saved_links = dict(world.links)
        self._saved_meta = _meta(world)

    def _rows(self, world: World) -> dict[str, tuple]:
        return {sid: _scene_row(i, s, self._lineages) for i, (sid, s) in
                enumerate(world.scenes.items())}

    def is_saved(self, world: World) -> bool:
        return not self._changes(world)[0] and self._saved_links == world.links \
            and self._saved_meta == _meta(world)

    def _changes(self, world: World):
        rows = self._rows(world)
        changed_rows = [r for sid, r in rows.items() if self._saved_rows.get(sid) != r]
        removed = [sid for sid in self._saved_rows if sid not in world.scenes]
        return changed_rows, removed, rows

    def save(self, world: World, progress=None) -> None:
        """Write what changed since the last save, in one transaction."""
        if self.read_only:
            raise WorldFileError(self.path, "was opened read-only; save it under another name")
        with self._lock:
            self._save_into(self._conn, world, progress, back_refs=self.backs_refs)

    backs_refs = True  # False for copies (autosave): the world's images never load from them

    def copy_to(self, world: World, path) -> "Document":
        """Write the world to another file (atomically) and return that file's document.

        This document stays as it was; the copy tracks its own saved state, so
        later saves into it are incremental. Used for crash-recovery autosaves.
        """
        copy = self._backup_to(world, Path(path))
        copy.backs_refs = False
        return copy

    def _backup_to(self, world: World, path: Path) -> "Document":
        """Copy this file with SQLite's backup API into a temporary file beside `path`,
        save the world's changes into it, rename it over `path`; the copy's document."""
        with self._lock:
            tmp = _temp_path(path)
            try:
                new = _connect(tmp, "rwc")
                try:
                    self._conn.backup(new)
                    copy = Document(tmp, new)
                    copy._saved_rows = dict(self._saved_rows)
                    copy._saved_tokens = dict(self._saved_tokens)
                    copy._saved_links = self._saved_links
                    copy._saved_meta = self._saved_meta
                    copy._save_into(new, world, back_refs=False)
                finally:
                    new.close()
                _commit_file(tmp, path)
            finally:
                if tmp.exists():
                    tmp.unlink()
        copy.path, copy._conn = path, _connect(path, "rw")
        copy._track_writes()
        return copy

    @staticmethod
    def _encode(kind: str, ref: ImageRef, lossless: bool) -> tuple[str, bytes]:
        """An imported panorama keeps its own file's bytes; generated ones are JPEG (quality
        95, several times smaller than PNG) unless the world asks for lossless PNG."""
        if kind == "stretch":
            return "png16log2", images.encode_stretch(ref.get())
        if kind == "depth":
            return "png16log2depth", depth.encode(ref.get())
        if kind == "holes":
            return "pngmask", images.encode_png(ref.get().astype(np.uint8) * 255)
        if kind == "source_map":
            return "pnglabels", images.encode_png(ref.get().astype(np.uint8))
        if kind == "thumbnail":
            return "jpeg", images.encode_jpeg(ref.get())
        if ref.encoded is not None:
            return ref.encoded
        if lossless:
            return "png", images.encode_png(ref.get())
        return "jpeg", images.encode_jpeg(ref.get(), PANORAMA_QUALITY)

    def _save_into(self, conn: sqlite3.Connection, world: World, progress=None,
                   back_refs: bool = True) -> None:
        changed_rows, removed, rows = self._changes(world)
        writes, deletes = [], []
        wanted = _images_of(world, self._thumbnails)
        for key, ref in wanted.items():
            if self._saved_tokens.get(key) != ref.token:
                writes.append((key, ref))
        for key in self._saved_tokens:
            if key not in wanted:
                deletes.append(key)
        # Encode before taking the write lock; keep lazy refs whose blob is replaced alive.
        def encode(item):
            (sid, kind), ref = item
            array = ref.get()
            fmt, data = self._encode(kind, ref, world.lossless)
            return (sid, kind, fmt, array.shape[1], array.shape[0], data)

        encoded = []
        # OpenCV's encoders release the GIL: encode on every core, in order.
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            for n, row in enumerate(pool.map(encode, writes)):
                encoded.append(row)
                if progress:
                    progress(n + 1, len(writes))
        for key in ([k for k, _ in writes] + deletes) if back_refs else ():
            old = self._lazy.get(key)
            loaded = old() if old else None
            if loaded is not None and wanted.get(key) is not loaded:
                loaded.materialize()
        meta = _meta(world)
        conn.execute("BEGIN IMMEDIATE")
        try:
            if conn is self._conn and self._data_version is not None and \
                    conn.execute("PRAGMA data_version").fetchone()[0] != self._data_version:
                raise WorldFileError(self.path, "was changed by another program since it was "
                                     "opened; not saved (save it under another name)")
            self._upgrade_schema(conn)
            conn.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                             list(meta.items()))
            for sid in removed:
                conn.execute("DELETE FROM scenes WHERE id = ?", (sid,))
                conn.execute("DELETE FROM images WHERE scene = ?", (sid,))
            conn.executemany("INSERT OR REPLACE INTO scenes (id, ord, title, prompt, x, y, col, "
                             "row, width, height, lineage, depth_origin) "
                             "VALUES (?,?,?,?,?,?,?,?,?,?,?,?)", changed_rows)
            conn.executemany("DELETE FROM images WHERE scene = ? AND kind = ?",
                             [k for k in deletes if k[0] not in removed])
            conn.executemany("INSERT OR REPLACE INTO images (scene, kind, format, width, height, "
                             "data) VALUES (?,?,?,?,?,?)", encoded)
            saved = self._saved_links
            if saved is None:   # nothing known of the file's links: all of them again
                conn.execute("DELETE FROM links")
                saved = {}
            if saved != world.links:   # what changed only (a big world has many)
                conn.executemany("DELETE FROM links WHERE source = ? AND target = ?",
                                 [key for key in saved if key not in world.links])
                conn.executemany("INSERT OR REPLACE INTO links (source, target, yaw, distance) "
                                 "VALUES (?,?,?,?)",
                                 [(l.source, l.target, l.yaw, l.distance)
                                  for key, l in world.links.items() if saved.get(key) != l])
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        # Saved images can now be dropped from memory and read back from the file.
        if back_refs:
            for (sid, kind), ref in writes:
                ref.back_with(lambda sid=sid, kind=kind: self.read_image(sid, kind))
                self._lazy[(sid, kind)] = weakref.ref(ref)
        self._remember(world, rows, wanted)
        if conn is self._conn:
            self.version = file_version(self.path)

    def _upgrade_schema(self, conn: sqlite3.Connection) -> None:
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        while version < SCHEMA_VERSION:
            for statement in MIGRATIONS[version]:
                conn.execute(statement)
            version += 1
            conn.execute(f"PRAGMA user_version = {version}")

    def save_as(self, world: World, path) -> None:
        """Write a consistent copy to `path` (atomically) and continue editing that file.

        Images this document loads lazily are in the copy under the same keys, so
        their loaders keep working against the new file.
        """
        check_output(path)  # a new file: never a FIFO, device or link replaced by one
        with self._lock:
            new_lock = _take_lock(Path(path), self.program, 0) if self.locking else None
            with _released_on_failure(new_lock):
                copy = self._backup_to(world, Path(path))
            self._conn.close()
            self._conn, self.path = copy._conn, copy.path
            self._saved_rows, self._saved_tokens = copy._saved_rows, copy._saved_tokens
            self._saved_links, self._saved_meta = copy._saved_links, copy._saved_meta
            self._track_writes()
            if self.lock:
                self.lock.release()
            self.lock, self.read_only = new_lock, False

    @classmethod
    def create(cls, world: World, path, progress=None, back_refs: bool = True,
               lock: bool = False, program: str | None = None,
               timeout: float | None = None) -> "Document":
        """Save a world that has no file yet (atomically) and return its document.

        With `back_refs` False (autosave copies) the world's images stay in memory
        rather than being re-pointed at the new file.
        """
        path = check_output(path)
        held = _take_lock(path, program, timeout) if lock else None
        with _released_on_failure(held):
            doc = cls._create(world, path, progress, back_refs)
        doc.lock, doc.locking, doc.program = held, lock, program
        return doc

    @classmethod
    def _create(cls, world: World, path: Path, progress, back_refs: bool) -> "Document":
        tmp = _temp_path(path)
        try:
            conn = _connect(tmp, "rwc")
            try:
                conn.execute("PRAGMA journal_mode = DELETE")  # a rollback journal, never WAL
                conn.execute("PRAGMA page_size = 16384")
                conn.execute("BEGIN")
                for statement in SCHEMA_V1.split(";"):
                    if statement.strip():
                        conn.execute(statement)
                conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                conn.execute("PRAGMA user_version = 1")
                conn.execute("COMMIT")
                doc = cls(tmp, conn)  # its first save upgrades it to SCHEMA_VERSION
                doc.backs_refs = back_refs
                doc._save_into(conn, world, progress, back_refs=back_refs)
            finally:
                conn.close()
            _commit_file(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        doc.path = path
        doc._conn = _connect(path, "rw")
        doc._track_writes()
        return doc

    def close(self) -> None:
        with self._lock:
            self._conn.close()
            if self.lock:
                self.lock.release()
                self.lock = None


def _decode_blob(path: Path, scene_id: str, kind: str, data, expected) -> np.ndarray:
    """An image blob of a world file as pixels, or WorldFileError naming what is wrong."""
    damaged = WorldFileError(path, f"scene {scene_id}: its {kind} image is damaged")
    if not isinstance(data, bytes):
        raise damaged  # TEXT or a number where the encoded image belongs
    if not data.startswith((b"\x89PNG\r\n\x1a\n", b"\xff\xd8")) and data[8:12] != b"WEBP":
        raise damaged  # only our own formats ever reach a decoder
    if problem := images.blob_problem(data):
        raise WorldFileError(path, f"scene {scene_id}: its {kind} image is damaged ({problem})")
    try:  # OpenCV's decoder refuses sizes past the pixel limit before allocating
        array = MAP_DECODERS.get(kind, images.decode)(data)
    except cv2.error:
        raise damaged from None
    if array is None or array.dtype != MAP_DTYPES.get(kind, np.uint8):
        raise damaged
    if kind not in MAP_DECODERS:  # a colour image
        if array.ndim == 2:
            array = cv2.cvtColor(array, cv2.COLOR_GRAY2BGR)
        elif array.ndim != 3 or array.shape[2] not in (3, 4):
            raise damaged
        array = np.ascontiguousarray(array[:, :, :3])
    if expected is not None and array.shape[:2] != expected:
        raise WorldFileError(path, f"scene {scene_id}: its {kind} image is "
                             f"{array.shape[1]}×{array.shape[0]}, the file says "
                             f"{expected[1]}×{expected[0]}")
    return array


def _mask(data: bytes) -> np.ndarray | None:
    grey = images.decode(data)
    return grey > 127 if grey is not None and grey.ndim == 2 else None


# The single-channel maps of a scene: how each is decoded and the type it decodes to.
def _labels(data: bytes) -> np.ndarray | None:
    grey = images.decode(data)
    return grey if grey is not None and grey.ndim == 2 and int(grey.max(initial=0)) <= \
        MAX_SOURCES else None


MAP_DECODERS = {"stretch": images.decode_stretch, "depth": depth.decode, "holes": _mask,
                "source_map": _labels}
MAP_DTYPES = {"stretch": np.float32, "depth": np.float32, "holes": np.bool_,
              "source_map": np.uint8}


def _images_of(world: World, thumbnails: dict) -> dict[tuple[str, str], ImageRef]:
    """Every image a save writes. Scenes are made with their thumbnails; one made without
    (by a script, say) gets one in the file, never in the model: a save only reads the
    world. `thumbnails` keeps those made, one per panorama, not one per save."""
    found = {}
    for sid, s in world.scenes.items():
        for kind in IMAGE_KINDS:
            if (ref := s.image(kind)) is not None:
                found[(sid, kind)] = ref
        if s.thumbnail is None and s.panorama is not None:
            token, made = thumbnails.get(sid, (None, None))
            if token != s.panorama.token or made is None:
                made = ImageRef(images.thumbnail(s.panorama.get()))
                thumbnails[sid] = (s.panorama.token, made)
            found[(sid, "thumbnail")] = made
    return found


def _meta(world: World) -> dict:
    return {"title": world.title, "prompt": world.prompt, "start": world.start or "",
            "camera_height": repr(float(world.camera_height)),
            "lossless": "1" if world.lossless else "0",
            "grid_spacing": "" if world.grid_spacing is None else repr(world.grid_spacing)}


def _scene_row(order: int, s: Scene, lineage_text) -> tuple:
    w, h = s.size
    col, row = s.cell if s.cell is not None else (None, None)
    return (s.id, order, s.title, s.prompt, float(s.position[0]), float(s.position[1]),
            col, row, w, h, lineage_text(s.lineage),
            s.depth_origin if s.depth is not None else None)


class LineageTexts:
    """Lineages' JSON, kept per lineage object: lineages are frozen and replaced, never
    changed, and every save of a big world asks for every scene's (most of its time)."""

    LIMIT = 1 << 18   # past it, the lineages of scenes long gone are forgotten

    def __init__(self) -> None:
        self._held: dict[int, tuple] = {}   # id: (lineage, its JSON)

    def __call__(self, lineage) -> str:
        held = self._held.get(id(lineage))
        if held is None or held[0] is not lineage:
            held = (lineage, json.dumps(lineage.to_dict(), allow_nan=False, sort_keys=True))
            if len(self._held) > self.LIMIT:
                self._held.clear()
            self._held[id(lineage)] = held
        return held[1]


def _temp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{time.monotonic_ns()}")


def _commit_file(tmp: Path, path: Path) -> None:
    """fsync `tmp`, then rename it over `path` so readers see old or new, never a mix."""
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    journal = path.with_name(path.name + "-journal")
    if journal.exists():
        # A hot journal belongs to the file being replaced; let SQLite roll it back first,
        # or it would be played into the new file.
        try:
            c = sqlite3.connect(path)
            c.execute("SELECT count(*) FROM sqlite_master").fetchone()
            c.close()
        except sqlite3.Error:
            pass
        if journal.exists():
            raise WorldFileError(path, "a crashed save left a journal that SQLite cannot roll back")
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def open_world(path, **options) -> tuple[World, Document]:
    return Document.open(path, **options)


def save_world(world: World, path, document: Document | None = None, progress=None,
               lock: bool = False, program: str | None = None,
               timeout: float | None = None) -> Document:
    """Save to `path`: incrementally if `document` is that file, else as a new file (holding
    its writer lock with `lock`, waiting up to `timeout` seconds for another writer)."""
    path = Path(path)
    if document is not None and document.path.resolve() == path.resolve():
        document.save(world, progress)
        return document
    if document is not None:
        document.save_as(world, path)
        return document
    return Document.create(world, path, progress, lock=lock, program=program, timeout=timeout)
