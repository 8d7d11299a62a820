"""Hostile data: ids that are paths, titles that are HTML. Ids are data, never paths."""

import json
import os
import re
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np

import pytest

from editor.world import document, images
from editor.ops import spawn
from editor import tours
from editor.tours import bundle
from editor.world.model import Scene, World, WorldError

ROOT = Path(__file__).resolve().parents[2]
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


# -- bounded, regular, typed: the reproductions of the reliability issue --------------------
def test_a_fifo_is_refused_at_once_as_a_tour_or_an_image(tmp_path):
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    for args in (["import", fifo, tmp_path / "w.world"], ["new", tmp_path / "n.world",
                                                         "--image", fifo]):
        r = subprocess.run([sys.executable, "-m", "editor", *map(str, args)], timeout=60,
                           capture_output=True, text=True,
                           env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert r.returncode == 1 and "not a regular file" in r.stderr, r.stderr
    folder = tmp_path / "dir.png"
    folder.mkdir()
    with pytest.raises(images.ImageLoadError, match="is a folder"):
        images.load_panorama(folder)


def test_marzipano_faces_past_the_limit_are_refused_before_allocation(tmp_path):
    import cv2
    for f in "bdflru":
        (tmp_path / "tiles" / "a" / "0" / f / "0").mkdir(parents=True)
        cv2.imwrite(str(tmp_path / "tiles" / "a" / "0" / f / "0" / "0.jpg"),
                    np.zeros((1, 1, 3), np.uint8))
    data = {"scenes": [{"id": "a", "levels": [{"tileSize": 5120, "size": 5120}]}]}
    (tmp_path / "data.js").write_text(f"var APP_DATA = {json.dumps(data)};")
    with pytest.raises(tours.TourImportError, match="past the image limit"):
        tours.import_tour(tmp_path)


def test_a_gpano_size_of_inf_is_ignored(tmp_path, small_demo_pano):
    from editor.world import gpano
    import cv2
    ok, buf = cv2.imencode(".jpg", small_demo_pano)
    jpeg = gpano.add_to_jpeg(buf.tobytes(), 256, 128, 0.0).replace(b'"256"', b'"inf"', 1)
    (tmp_path / "p.jpg").write_bytes(jpeg)
    world = tours.import_tour([tmp_path / "p.jpg"])
    assert world.scenes["s1"].size == (256, 128)


@pytest.mark.parametrize("change, needle", [
    (lambda d: d["scenes"][0].update(cell="ab"), "cell"),
    (lambda d: d.update(camera_height=5), "camera_height"),
    (lambda d: d["scenes"][0].update(position=["x", 1]), "position"),
    (lambda d: d["scenes"][1].update(cell=d["scenes"][0]["cell"]), "both in cell"),
    (lambda d: d["scenes"][0].pop("levels"), "levels"),
    (lambda d: d["links"][0].update(yaw="Infinity"), "yaw"),
])
def test_a_bundle_that_would_make_a_broken_world_is_refused(tmp_path, hostile_world, change,
                                                            needle):
    out = tours.export_world(hostile_world, tmp_path / "tour", "web")
    page = (out / "index.html").read_text()
    m = re.search(r'type="application/json">(.*?)</script>', page, re.S)
    data = json.loads(m.group(1))
    change(data)
    (out / "index.html").write_text(page.replace(m.group(1), bundle.json_for_html(data)))
    with pytest.raises(tours.TourImportError, match=needle):
        tours.import_tour(out)


@pytest.mark.parametrize("sql, needle", [
    ("UPDATE scenes SET col = 0, row = 0", "both in cell"),
    ("UPDATE links SET target = source WHERE rowid = (SELECT min(rowid) FROM links)",
     "links to itself"),
    ("UPDATE links SET distance = -1", "negative distance"),
    ("UPDATE scenes SET lineage = '" + "[" * 100_000 + "]" * 100_000 + "'", "lineage"),
    ("UPDATE scenes SET lineage = '{\"yaw\": \"abc\"}'", "lineage yaw"),
    ("UPDATE scenes SET col = 10000000000", "grid column"),
])
def test_damaged_rows_are_refused_by_name(tmp_path, small_world, sql, needle):
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    with sqlite3.connect(path) as db:
        db.execute(sql)
    db.close()
    with pytest.raises(document.WorldFileError, match=needle):
        document.open_world(path)


@pytest.mark.parametrize("blob", ["'text, not an image'", "x'00'", "rgba"])
def test_damaged_image_blobs_are_an_error_naming_the_scene(tmp_path, small_world, blob):
    import cv2
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    with sqlite3.connect(path) as db:
        if blob == "rgba":
            w, h = small_world.scenes["s2"].size
            ok, png = cv2.imencode(".png", np.zeros((h, w, 4), np.uint8))
            db.execute("UPDATE images SET data = ? WHERE scene = 's2' AND kind = 'panorama'",
                       (png.tobytes(),))
        else:
            db.execute(f"UPDATE images SET data = {blob} WHERE scene = 's2' AND kind = "
                       "'panorama'")
    db.close()
    world, doc = document.open_world(path)
    try:
        if blob == "rgba":  # alpha is dropped, as for images coming in
            assert world.scenes["s2"].panorama.get().shape[2] == 3
        else:
            with pytest.raises(document.WorldFileError, match="s2: its panorama image"):
                world.scenes["s2"].panorama.get()
    finally:
        doc.close()


@pytest.mark.parametrize("as_zip", [False, True])
def test_a_full_disk_fails_an_export_in_one_line_and_leaves_nothing(tmp_path, hostile_world,
                                                                     monkeypatch, as_zip):
    writes = {"n": 0}
    real_write = bundle.ZipWriter.write if as_zip else bundle.FolderWriter.write

    def full(self, name, data):
        writes["n"] += 1
        if writes["n"] > 3:
            raise OSError(28, "No space left on device")
        return real_write(self, name, data)
    monkeypatch.setattr(bundle.ZipWriter if as_zip else bundle.FolderWriter, "write", full)
    if as_zip:  # and the central directory cannot be written either, the first time
        real_close, failed = bundle.zipfile.ZipFile.close, []

        def close(self):
            if not failed:
                failed.append(True)
                raise OSError(28, "No space left on device")
            return real_close(self)
        monkeypatch.setattr(bundle.zipfile.ZipFile, "close", close)
    with pytest.raises(tours.ExportError, match=r"tour.*No space left on device"):
        tours.export_world(hostile_world, tmp_path / "tour", "web", as_zip=as_zip)
    assert os.listdir(tmp_path) == []
