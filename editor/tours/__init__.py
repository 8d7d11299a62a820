"""Tours in and out: Unroll's web tour, Pannellum and Marzipano, one module per format
(each writes and reads itself), plus GPano JPEGs in. `bundle` holds what they share;
`mesh_export` writes the 3-D files (GLB meshes, PLY points).

`export_world` writes a bundle (folder or zip) or a 3-D file atomically; `import_tour`
reads a tour file, folder or zip, or a list of panorama JPEGs, into a `World` in memory.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from ..world import images
from ..world.model import World
from ..restoration.restore import check_cancel
from . import marzipano, mesh_export, pannellum, unroll_web
from .. import __version__
from ..world.outputs import output_problem, write_bytes
from ..base.paths import file_problem
from .bundle import (MARKER, Builder, ExportError, FolderWriter, TourImportError, ZipWriter,
                     is_bundle, load_panorama_file, page_info, read_text, remove_stale_temps,
                     safe_extract)
from .jsobject import parse_js_object
from .mesh_export import MeshOptions

FORMATS = ("web", "pannellum", "marzipano")   # bundles: a folder or a zip
MODEL_FORMATS = ("glb", "ply")                # 3-D: one file
WRITERS = {"web": unroll_web.write, "pannellum": pannellum.write, "marzipano": marzipano.write}
# Tours whose pages load their images by URL, which browsers refuse from file://.
NEEDS_SERVER = ("pannellum", "marzipano")
__all__ = ["FORMATS", "MODEL_FORMATS", "NEEDS_SERVER", "ExportError", "MeshOptions",
           "TourImportError", "export_world", "import_tour"]


def export_world(world: World, out, fmt: str = "web", as_zip: bool = False,
                 max_width: int | None = None, progress=None, cancel=None,
                 overwrite: bool = True, mesh_options: MeshOptions | None = None) -> Path:
    """Write `world` as a bundle at `out` (a folder, or out.zip with `as_zip`), or as one
    3-D file (`glb`, `ply`: out.glb, out.ply; `max_width` caps the glb's textures)."""
    if fmt not in FORMATS + MODEL_FORMATS:
        raise ExportError(f"unknown export format {fmt!r} (choose from "
                          f"{', '.join(FORMATS + MODEL_FORMATS)})")
    if not world.scenes:
        raise ExportError("the world has no scenes to export")
    if fmt in MODEL_FORMATS:
        if as_zip:
            raise ExportError(f"a {fmt} export is one file, not a zip")
        return _export_model(world, Path(out), fmt, max_width, progress, cancel, overwrite,
                             mesh_options or MeshOptions())
    out = _target(Path(out), ".zip" if as_zip else None, overwrite, is_bundle,
                  "a bundle Unroll wrote")
    with _folders_made_for(out):
        try:
            writer = ZipWriter(out) if as_zip else FolderWriter(out)
        except OSError as exc:
            raise ExportError(f"{out}: cannot write here ({exc.strerror or exc})") from None
        try:
            WRITERS[fmt](world, writer, max_width, progress, cancel)
            check_cancel(cancel)
            writer.write(MARKER, json.dumps({"generator": "Unroll", "format": fmt,
                                             "version": __version__}))
            writer.commit()
        except OSError as exc:
            writer.abort()
            raise ExportError(f"{out}: writing failed ({exc.strerror or exc}); nothing was "
                              "written") from None
        except BaseException:
            writer.abort()
            raise
    return out


@contextmanager
def _folders_made_for(out: Path):
    """Make the missing folders `out` goes in; if the export fails, remove those made
    (while still empty), so a failure leaves nothing behind."""
    missing = [p for p in (out.parent, *out.parent.parents) if not p.exists()]
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(out)
    except OSError as exc:
        raise ExportError(f"{out}: cannot write here ({exc.strerror or exc})") from None
    try:
        yield
    except BaseException:
        for folder in missing:  # the innermost first
            try:
                folder.rmdir()
            except OSError:
                break
        raise


def _target(out: Path, suffix: str | None, overwrite: bool, replaceable, what: str) -> Path:
    """The checked path to export to: `suffix` added when missing (None: a folder); an
    existing one only with `overwrite` and only when `replaceable` (an earlier export,
    never a folder or file of the user's)."""
    if not out.name or out.name in (".", ".."):
        raise ExportError(f"{str(out)!r}: not a name to export to")
    if suffix and out.suffix.lower() != suffix:
        out = out.with_name(out.name + suffix)
    if out.is_symlink():
        raise ExportError(f"{out}: is a symbolic link; export to the folder it points to")
    if suffix and (problem := output_problem(out)):  # before reading it: a FIFO would hang
        raise ExportError(f"{out}: {problem}")
    if out.exists() and not overwrite:
        raise ExportError(f"{out}: already exists")
    if out.exists() and out.is_dir() != (suffix is None):
        raise ExportError(f"{out}: exists and is a {'folder' if out.is_dir() else 'file'}")
    if out.exists() and not replaceable(out):
        raise ExportError(f"{out}: exists and is not {what}; refusing to replace it "
                          "(choose a new name)")
    return out


def _export_model(world: World, out: Path, fmt: str, max_width: int | None, progress,
                  cancel, overwrite: bool, options: MeshOptions) -> Path:
    out = _target(out, "." + fmt, overwrite, lambda p: mesh_export.is_model_file(p, fmt),
                  f"a {fmt.upper()} file")
    if max_width:
        options = replace(options, texture_width=min(max_width, options.texture_width))
    data = mesh_export.WRITERS[fmt](world, options, progress, cancel)
    with _folders_made_for(out):
        try:
            write_bytes(out, data)
        except OSError as exc:
            raise ExportError(f"{out}: writing failed ({exc.strerror or exc}); nothing was "
                              "written") from None
    return out


def from_jpegs(paths: list[Path]) -> World:
    b = Builder(paths[0].stem if len(paths) == 1 else "Imported panoramas", str(paths[0]))
    for n, p in enumerate(paths):
        try:
            pano, encoded = load_panorama_file(p)
        except images.ImageLoadError as exc:
            raise TourImportError(str(exc)) from None
        b.add(f"s{n + 1}", p.stem, pano, f"import:{p.name}", encoded=encoded)
    return b.finish("s1")


def _from_folder(root: Path, what: str, name: str) -> World:
    """A tour in a folder; `name` (the folder's or the zip's) titles a tour without one."""
    index = root / "index.html"
    title, description = None, ""
    if index.is_file():
        page = read_text(index)
        if 'id="unroll-world"' in page:
            return unroll_web.read(root, page, what)
        title, description = page_info(page)
        if "pannellum" in page and "viewer" in page:
            try:
                return pannellum.read(pannellum.config_from_html(page, str(index)), root, what,
                                      title or name, description)
            except TourImportError:
                if not (root / "tour.json").is_file():
                    raise
    if (root / "tour.json").is_file():
        return pannellum.read(parse_js_object(read_text(root / "tour.json"), what), root, what,
                              title or name, description)
    if (root / "data.js").is_file():
        return marzipano.read(read_text(root / "data.js"), root, what, title or name)
    inner = [p for p in root.iterdir() if p.is_dir()]
    if len(inner) == 1 and not any(p.is_file() for p in root.iterdir()):
        return _from_folder(inner[0], what, name)  # a zip with one top folder
    raise TourImportError(f"{what}: no tour found (expected an Unroll index.html, a Pannellum "
                          "tour.json or page, or a Marzipano data.js)")


def import_tour(source) -> World:
    """A World from a tour file or folder (or a list of GPano JPEGs)."""
    if isinstance(source, (list, tuple)):
        paths = [Path(p) for p in source]
        for p in paths:
            if file_problem(p):
                raise TourImportError(f"{p}: {file_problem(p)}")
        return from_jpegs(paths)
    path = Path(source)
    what = str(path)
    if not path.exists():
        raise TourImportError(f"{path}: no such file or folder")
    if path.is_dir():
        return _from_folder(path, what, path.name)
    if file_problem(path):
        raise TourImportError(f"{path}: {file_problem(path)}")
    suffix = path.suffix.lower()
    if suffix == ".zip":
        tmp = Path(tempfile.mkdtemp(prefix="unroll-import-"))
        try:
            safe_extract(path, tmp)
            return _from_folder(tmp, what, path.stem)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    if suffix == ".json":
        return pannellum.read(parse_js_object(read_text(path), what), path.parent, what,
                              path.parent.name)
    if suffix in (".html", ".htm"):
        page = read_text(path)
        if 'id="unroll-world"' in page:
            return unroll_web.read(path.parent, page, what)
        title, description = page_info(page)
        return pannellum.read(pannellum.config_from_html(page, what), path.parent, what,
                              title or path.stem, description)
    if suffix == ".js":
        return marzipano.read(read_text(path), path.parent, what, path.parent.name)
    if suffix in (".jpg", ".jpeg", ".png", ".webp", ".tif", ".tiff"):
        return from_jpegs([path])
    raise TourImportError(f"{path}: not a tour Unroll knows (.json, .html, .js, .zip, a "
                          "folder, or panorama images)")
