"""One error tree (editor/errors.py): every exception Unroll defines is an UnrollError of one
kind, or Cancelled; the CLI reports those one line each and anything else as a bug; only
what a world file holds is ever called damage."""

import importlib
import inspect
import pkgutil
import shutil
import sqlite3

import numpy as np
import pytest

import editor
from editor.world import document
from editor.base import errors
from editor.base.errors import (BadInput, Cancelled, RestoreError, ServeError, TourError,
                                UnrollError, WorldError, WorldFileError)

KINDS = {BadInput, WorldError, WorldFileError, RestoreError, TourError, ServeError}


def defined_exceptions() -> dict[str, type]:
    """Every exception class defined in a module of editor/ (all imported; Qt too)."""
    found = {}
    for info in pkgutil.walk_packages(editor.__path__, "editor."):
        if info.name == "editor.__main__":
            continue  # running it starts Unroll
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if inspect.isclass(obj) and issubclass(obj, BaseException) \
                    and obj.__module__ == info.name:
                found[f"{info.name}.{name}"] = obj
    return found


def test_every_exception_of_unroll_is_an_unroll_error_of_one_kind_or_cancelled():
    found = defined_exceptions()
    assert len(found) >= 20 and "editor.world.images.ImageLoadError" in found
    for name, cls in found.items():
        if cls is Cancelled:
            assert not issubclass(cls, UnrollError)  # a stop the user asked for: no failure
            continue
        assert issubclass(cls, UnrollError), name
        assert cls is UnrollError or cls in KINDS or issubclass(cls, tuple(KINDS)), name
    # The root's children are the kinds, nothing else: a new class picks a kind.
    assert set(UnrollError.__subclasses__()) == KINDS


def test_the_specific_classes_sit_under_their_kind():
    from editor.cli import commands as cli, serve
    from editor.world import depth, images, outputs, world_lock
    from editor.restoration import depth_model, diffusion, onnx_session, restore
    from editor.geometry import equirect
    from editor.ops import grow_ray, model_files, spawn
    from editor import tours, warp
    from editor.world import model
    tree = {BadInput: [cli.CliError, images.ImageLoadError, equirect.PanoramaFormatError,
                       depth.DepthFileError, warp.WarpParameterError, outputs.OutputError,
                       grow_ray.RayMissing],
            WorldError: [model.WorldError, spawn.PlaceTaken],
            WorldFileError: [document.WorldFileError, document.WorldLockedError,
                             document.WorldFileDamage, world_lock.LockFileError],
            RestoreError: [restore.RestoreError, depth_model.DepthModelError,
                           diffusion.ModelFolderError, onnx_session.ModelContractError,
                           model_files.ModelMismatch],
            TourError: [tours.ExportError, tours.TourImportError],
            ServeError: [serve.ServeError, serve.DamagedError]}
    for kind, classes in tree.items():
        for cls in classes:
            assert issubclass(cls, kind), cls
    assert restore.Cancelled is Cancelled
    # The bases they had before the tree stay, for the code (and libraries) that catch them.
    for cls in (model.WorldError, images.ImageLoadError, equirect.PanoramaFormatError,
                depth.DepthFileError, warp.WarpParameterError, tours.TourImportError):
        assert issubclass(cls, ValueError), cls
    assert issubclass(RestoreError, RuntimeError) and issubclass(outputs.OutputError, OSError)


def test_the_cli_reports_unroll_errors_oserrors_and_sqlite_errors_and_nothing_else(
        monkeypatch, tmp_path, capsys):
    from editor.cli import commands as cli
    assert cli.REPORTED == (UnrollError, OSError, sqlite3.Error)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    reported = [cli.CliError("bad flag"), WorldError("no scene 'x'"),
                WorldFileError("w.world", "made by a newer Unroll"), RestoreError("no model"),
                TourError("no tour"), ServeError("no port"), BadInput("no use"),
                FileNotFoundError(2, "No such file or directory", "x.png"),
                sqlite3.OperationalError("disk I/O error")]
    for exc in reported:
        def fail(args, exc=exc):
            raise exc
        monkeypatch.setitem(cli.COMMANDS, "info", fail)
        assert cli.run(["info", "x.world"]) == 1, exc
        err = capsys.readouterr().err
        assert err.startswith("unroll info: error: ") and err.count("\n") == 1, err
    for exc in (TypeError("a bug"), KeyError("a bug"), ValueError("a bug"), Cancelled()):
        def fail(args, exc=exc):
            raise exc
        monkeypatch.setitem(cli.COMMANDS, "info", fail)
        assert cli.run(["info", "x.world"]) == cli.EXIT_BUG, exc
        assert "this is a bug in Unroll" in capsys.readouterr().err


@pytest.fixture
def world_file(tmp_path, small_world):
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    return path


def test_a_bug_while_reading_a_world_is_a_bug_not_a_damaged_file(world_file, monkeypatch,
                                                                  tmp_path, capsys):
    from editor.cli import commands as cli

    def broken(d):
        raise TypeError("a bug in Unroll's reader")
    monkeypatch.setattr(document.Lineage, "from_dict", staticmethod(broken))
    with pytest.raises(TypeError, match="a bug in Unroll's reader"):
        document.open_world(world_file)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cli.run(["info", str(world_file)]) == cli.EXIT_BUG
    err = capsys.readouterr().err
    assert "internal error (TypeError" in err and "damaged" not in err


# SQLite values of every type and shape a row may hold instead of what Unroll wrote.
VALUES = ["NULL", "0", "-1", "9223372036854775807", "1.5", "1e308", "'abc'", "''", "x'00ff'",
          "'{}'", "'[]'", "'null'", "'{\"parent\": 5}'", "'{\"settings\": []}'",
          "'{\"sources\": [{\"id\": 1, \"geometry\": \"d\", \"share\": 0.5}]}'",
          "'{\"settings\": {\"a\": 1e999}}'", "'s1'", "'panorama'", "char(7)"]
COLUMNS = {"scenes": ["id", "ord", "title", "prompt", "x", "y", "col", "row", "width", "height",
                      "lineage", "depth_origin"],
           "links": ["source", "target", "yaw", "distance"],
           "meta": ["key", "value"],
           "images": ["scene", "kind", "format", "width", "height", "data"]}
CHANGES = [f"UPDATE {table} SET {column} = {value}" for table, columns in COLUMNS.items()
           for column in columns for value in VALUES] + [
    "UPDATE meta SET value = 'abc' WHERE key = 'camera_height'",
    "UPDATE meta SET value = '5' WHERE key = 'camera_height'", "DELETE FROM meta",
    "PRAGMA user_version = 0", "PRAGMA user_version = 1", "DROP TABLE links",
    "ALTER TABLE scenes DROP COLUMN depth_origin", "INSERT INTO meta VALUES (5, 6)"]


def test_any_value_in_any_column_opens_or_is_a_world_file_error(world_file, tmp_path):
    """What the file holds is checked before it is trusted: a changed value gives a world
    (its images loading, or each a WorldFileError) or a WorldFileError, never another
    error, which would now be reported as a bug."""
    damaged = 0
    for sql in CHANGES:
        path = tmp_path / "changed.world"
        shutil.copy(world_file, path)
        db = sqlite3.connect(path)
        try:
            with db:
                db.execute(sql)
        except sqlite3.IntegrityError:
            continue  # the schema itself refuses it (two scenes with one id)
        finally:
            db.close()
        try:
            world, doc = document.open_world(path)
        except WorldFileError:
            damaged += 1
            continue
        try:
            for scene in world.scenes.values():
                for kind in ("panorama", "depth", "thumbnail"):
                    if (ref := scene.image(kind)) is not None:
                        try:
                            ref.get()
                        except WorldFileError:
                            pass
        finally:
            doc.close()
    assert damaged > 150


def test_an_infinite_number_in_the_settings_is_damage_named_as_such(world_file):
    with sqlite3.connect(world_file) as db:
        db.execute("UPDATE scenes SET lineage = '{\"settings\": {\"a\": [1, -1e999]}}'")
    db.close()
    with pytest.raises(WorldFileError, match="damaged .lineage settings of s1 hold a number "
                                             "that is not finite"):
        document.open_world(world_file)


def test_a_world_without_depth_is_refused_with_one_type_wherever_it_is_asked(small_world):
    from editor.ops import fusion, spawn
    from editor.warp import WarpParameterError
    parent = small_world.scene("s1")
    assert parent.depth is None
    with pytest.raises(WarpParameterError, match="has no depth"):
        spawn.check_spawn(0.3, "depth", None, small_world, parent)
    with pytest.raises(WarpParameterError, match="has no depth"):
        spawn.spawn_scene(parent.panorama.get(), spawn.SpawnRequest("s1", 0.0, 0.3, "depth"))
    bare = small_world.scene("s2")
    bare.panorama = None
    with pytest.raises(WorldError, match="has no panorama"):
        fusion.source_view(bare)


def test_an_image_format_unroll_cannot_write_is_an_output_error_and_one_line(tmp_path,
                                                                             capsys):
    from editor.cli import commands as cli
    from editor.world import images
    from editor.world.outputs import OutputError
    out = tmp_path / "demo.xyz"
    for refuse in (images.check_writable_suffix,
                   lambda path: images.save_image(path, np.zeros((4, 8, 3), np.uint8))):
        with pytest.raises(OutputError, match=r"demo\.xyz: cannot write \.xyz images"):
            refuse(out)
    assert cli.run(["demo", str(out), "--width", "64"]) == 1
    err = capsys.readouterr().err
    assert err == f"unroll demo: error: {out}: cannot write .xyz images (use one of .png, " \
                  ".jpg, .jpeg, .webp, .tif, .tiff, .bmp)\n"
    assert not out.exists()


def test_a_held_lock_is_the_world_locked_error_that_opening_reports(world_file):
    from editor.world.world_lock import WorldLock
    held = WorldLock(world_file, "the editor").acquire(0)
    try:
        with pytest.raises(document.WorldLockedError) as direct:
            WorldLock(world_file).acquire(0)
        with pytest.raises(document.WorldLockedError) as opening:
            document.open_world(world_file, lock=True, timeout=0)
    finally:
        held.release()
    assert str(direct.value) == str(opening.value)
    assert str(opening.value).startswith(f"{world_file}: is being changed by the editor (pid ")
    assert direct.value.holder.startswith("the editor (pid")


def test_errors_imports_nothing_of_unroll():
    source = inspect.getsource(errors)
    assert "from ." not in source and "import editor" not in source
