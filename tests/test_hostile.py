"""Hostile data: ids that are paths, titles that are HTML. Ids are data, never paths."""

import json
import os
import re
import sqlite3
import subprocess

import pytest

from editor import document, spawn, tours
from editor.tours import bundle
from editor.model import Scene, World, WorldError

PATH_ID = "../../../../x/PWNED"
HTML_TITLE = "<img src=x onerror=alert(1)>"


def files_under(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def hostile_world(small_demo_pano):
    """A world whose scene ids are a path, a Windows device name and HTML."""
    world = World("World", "a plaza")
    for n, sid in enumerate([PATH_ID, "CON", '"><b id=x>', "s1"]):
        pano = small_demo_pano if n == 0 else small_demo_pano[:, ::-1].copy()
        world.add_scene(Scene(sid, HTML_TITLE, (0.3 * n, 0.0), (n, 0),
                              panorama=spawn.ImageRef(pano)))
    world.connect(PATH_ID, "CON")
    world.connect(PATH_ID, "s1")
    return world


@pytest.mark.parametrize("fmt", tours.FORMATS)
@pytest.mark.parametrize("as_zip", [False, True])
def test_export_never_leaves_its_folder(tmp_path, hostile_world, fmt, as_zip):
    root = tmp_path / "a" / "b" / "c" / "d"
    root.mkdir(parents=True)
    out = tours.export_world(hostile_world, root / "tour", fmt, as_zip=as_zip)
    assert sorted(os.listdir(root)) == [out.name]
    assert files_under(tmp_path) == files_under(tmp_path)  # (listing itself works)
    assert not list(tmp_path.rglob("PWNED*")) and not (tmp_path / "x").exists()
    if not as_zip:
        for p in out.rglob("*"):
            assert p.resolve().is_relative_to(out.resolve())
            assert not p.name.startswith(".")


@pytest.mark.parametrize("fmt", tours.FORMATS)
def test_hostile_ids_round_trip_as_data(tmp_path, hostile_world, fmt):
    out = tours.export_world(hostile_world, tmp_path / "tour", fmt)
    world = tours.import_tour(out)
    assert len(world.scenes) == 4 and len(world.links) == 4
    assert {s.title for s in world.scenes.values()} == {HTML_TITLE}
    if fmt != "marzipano":  # Marzipano's ids are its tile folder names
        assert set(world.scenes) == set(hostile_world.scenes)


def test_file_names_are_safe_unique_and_keep_plain_ids():
    names = bundle.file_names(["s1", "S1", PATH_ID, "scene-2", "", "a" * 70, "ok_id-3"])
    assert names["s1"] == "s1" and names["ok_id-3"] == "ok_id-3" and names["scene-2"] == "scene-2"
    assert len({n.lower() for n in names.values()}) == len(names)
    for n in names.values():
        assert bundle.SAFE_NAME.fullmatch(n)


@pytest.mark.parametrize("name", ["../x", "/etc/x", "a/../../x", ".hidden", "a/.b/c", "", "a\\b"])
def test_writers_refuse_paths_outside_the_bundle(tmp_path, name):
    for writer in (bundle.FolderWriter(tmp_path / "out"), bundle.ZipWriter(tmp_path / "o.zip")):
        try:
            with pytest.raises(tours.ExportError):
                writer.write(name, b"x")
        finally:
            writer.abort()
    assert os.listdir(tmp_path) == []


def test_pannellum_escapes_html(tmp_path, hostile_world):
    out = tours.export_world(hostile_world, tmp_path / "tour", "pannellum")
    config = json.loads((out / "tour.json").read_text())
    assert config["escapeHTML"] is True  # read from the top level only
    page = (out / "index.html").read_text()
    assert "<img" not in page


def test_marzipano_page_uses_no_inherited_keys(tmp_path, hostile_world):
    out = tours.export_world(hostile_world, tmp_path / "tour", "marzipano")
    script = (out / "index.js").read_text()
    assert "Object.create(null)" in script and "innerHTML" not in script
    data = json.loads(re.search(r"APP_DATA = (.*);", (out / "data.js").read_text(), re.S)[1])
    for scene in data["scenes"]:
        assert bundle.SAFE_NAME.fullmatch(scene["id"])
        assert all(bundle.SAFE_NAME.fullmatch(h["target"]) for h in scene["linkHotspots"])


@pytest.mark.parametrize("sid", ["", "   ", "a\x00b", "a\nb", "a\u202eb", "x" * 129, 5, None])
def test_bad_ids_are_refused_by_the_model(sid):
    with pytest.raises(WorldError):
        World().add_scene(Scene(sid, "t"))


def test_a_world_file_with_a_control_character_id_is_damaged(tmp_path, small_world):
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    with sqlite3.connect(path) as db:
        db.execute("UPDATE scenes SET id = 'a\nb' WHERE id = 's2'")
        db.execute("DELETE FROM links")
    db.close()
    with pytest.raises(document.WorldFileError, match="control characters"):
        document.open_world(path)


def test_an_imported_tour_with_a_bad_id_is_refused(tmp_path, small_demo_pano):
    import cv2
    cv2.imwrite(str(tmp_path / "p.jpg"), small_demo_pano)
    config = {"default": {"firstScene": "a\u0007"},
              "scenes": {"a\u0007": {"type": "equirectangular", "panorama": "p.jpg"}}}
    (tmp_path / "tour.json").write_text(json.dumps(config))
    with pytest.raises(tours.TourImportError, match=r"tour.json.*control characters"):
        tours.import_tour(tmp_path / "tour.json")


def test_force_replaces_an_earlier_export_never_a_users_folder(tmp_path, hostile_world):
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "thesis.txt").write_text("years of work")
    with pytest.raises(tours.ExportError, match="not a bundle Unroll wrote"):
        tours.export_world(hostile_world, mine, "web", overwrite=True)
    assert (mine / "thesis.txt").read_text() == "years of work"
    out = tours.export_world(hostile_world, tmp_path / "tour", "pannellum")
    again = tours.export_world(hostile_world, out, "web", overwrite=True)
    assert (again / bundle.MARKER).is_file() and (again / "unroll-viewer.js").is_file()
    (tmp_path / "notes.zip").write_bytes(b"PK\x05\x06" + b"\0" * 18)  # an empty zip
    with pytest.raises(tours.ExportError, match="not a bundle"):
        tours.export_world(hostile_world, tmp_path / "notes", "web", as_zip=True)


def test_the_leftovers_of_a_killed_export_are_cleaned_by_the_next(tmp_path, hostile_world):
    dead = subprocess.run(["sh", "-c", "echo $$"], capture_output=True, text=True)
    pid = int(dead.stdout)  # a process that has exited
    stale = tmp_path / f".tour.tmp-{pid}-abc"
    (stale / "scenes").mkdir(parents=True)
    (tmp_path / f".tour.old-{pid}").mkdir()
    running = tmp_path / f".tour.tmp-{os.getpid()}-xyz"  # ours, still alive: kept
    running.mkdir()
    tours.export_world(hostile_world, tmp_path / "tour", "web")
    assert sorted(os.listdir(tmp_path)) == sorted(["tour", running.name])


def test_windows_device_names_are_never_file_names():
    names = bundle.file_names(["CON", "nul", "Com1", "lpt9", "console"])
    assert names["console"] == "console"
    assert all(n.startswith("scene-") for k, n in names.items() if k != "console")


@pytest.mark.parametrize("out", ["", ".", "a/.."])
def test_an_export_to_no_name_is_one_clear_error(tmp_path, hostile_world, out):
    with pytest.raises(tours.ExportError, match="not a name"):
        tours.export_world(hostile_world, out, "web")
