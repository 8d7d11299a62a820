"""The world file: round trip, incremental saves, atomicity under kill -9, bad files."""

import os
import random
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from editor.world import document, images
from editor.world.document import WorldFileError
from editor.world.model import ImageRef, Scene

from conftest import noisy_pano


def same_world(a, b):
    assert a.title == b.title and a.prompt == b.prompt and a.start == b.start
    assert list(a.scenes) == list(b.scenes)
    for sid, s in a.scenes.items():
        t = b.scenes[sid]
        assert (s.title, s.prompt, s.cell, s.lineage) == (t.title, t.prompt, t.cell, t.lineage)
        assert np.allclose(s.position, t.position)
        for kind in ("panorama", "distorted"):
            x, y = s.image(kind), t.image(kind)
            assert (x is None) == (y is None)
            if x is not None and a.lossless:
                assert np.array_equal(x.get(), y.get()), (sid, kind)
            elif x is not None:  # JPEG quality 95
                diff = np.abs(x.get().astype(int) - y.get().astype(int))
                assert diff.mean() < 3 and x.get().shape == y.get().shape, (sid, kind)
        if s.stretch is not None:
            assert np.allclose(s.stretch.get(), t.stretch.get(), rtol=1e-3)
    assert a.links == b.links


def test_round_trip(tmp_path, small_world):
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    world, doc = document.open_world(path)
    same_world(small_world, world)
    assert world.scenes["s2"].lineage.parent == "s1"
    from editor.restoration.restore import resolve_backend
    assert world.scenes["s2"].lineage.backend == resolve_backend("auto")
    doc.close()


def test_open_is_lazy_and_images_load_on_demand(tmp_path, small_world):
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    world, doc = document.open_world(path)
    assert not any(s.panorama.loaded for s in world.scenes.values())
    assert world.scenes["s1"].size == (256, 128)
    world.scenes["s2"].panorama.get()
    assert world.scenes["s2"].panorama.loaded and not world.scenes["s1"].panorama.loaded
    assert world.scenes["s2"].panorama.release() and not world.scenes["s2"].panorama.loaded
    doc.close()


def test_incremental_save_rewrites_only_what_changed(tmp_path, small_world, monkeypatch):
    path = tmp_path / "w.world"
    small_world.lossless = True  # PNG, so the noisy panorama below comes back exactly
    doc = document.save_world(small_world, path)
    encoded = []
    real = images.encode_png
    monkeypatch.setattr(images, "encode_png", lambda a, *k: encoded.append(a.shape) or real(a))
    small_world.update_scene("s2", title="renamed")
    doc.save(small_world)
    assert encoded == []  # a rename writes no image
    small_world.update_scene("s3", panorama=ImageRef(noisy_pano(128)))
    doc.save(small_world)
    assert encoded == [(128, 256, 3)]
    assert doc.is_saved(small_world)
    doc.close()
    world, doc = document.open_world(path)
    assert world.scenes["s2"].title == "renamed"
    assert np.array_equal(world.scenes["s3"].panorama.get(), noisy_pano(128))
    doc.close()


def test_a_save_writes_only_the_links_and_rows_that_changed(tmp_path, small_world):
    """Links removed, added and moved, a lineage replaced: the file ends as the world is, and
    the statements carry only those (a big world's save was every row and link each time)."""
    from dataclasses import replace
    path = tmp_path / "w.world"
    doc = document.save_world(small_world, path)
    statements = []
    doc._conn.set_trace_callback(statements.append)
    (a, b), (c, d) = list(small_world.links)[:2]
    small_world.remove_link(a, b)
    small_world.links[(c, d)] = replace(small_world.links[(c, d)], yaw=12.5)
    small_world.add_link("s2", "s3")
    small_world.update_scene("s2", lineage=replace(small_world.scene("s2").lineage, seed=7))
    doc.save(small_world)
    doc._conn.set_trace_callback(None)
    links = [t for t in statements if "links" in t]
    assert not any("DELETE FROM links WHERE" not in t for t in links if "DELETE" in t)
    assert sum("INSERT OR REPLACE INTO links" in t for t in links) == 2   # moved, added
    assert sum("INSERT OR REPLACE INTO scenes" in t for t in statements) == 1  # s2 only
    doc.close()
    world, doc = document.open_world(path)
    assert world.links == small_world.links and world.scene("s2").lineage.seed == 7
    doc.close()


def test_removing_a_scene_after_save_keeps_undo_refs_loadable(tmp_path, small_world):
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    world, doc = document.open_world(path)
    scene, links = world.remove_scene("s3")
    doc.save(world)
    # An undo puts the scene back: its lazy panorama must still load.
    world.add_scene(scene)
    for l in links:
        world.add_link(l.source, l.target, l.yaw, l.distance)
    assert scene.panorama.get().shape == (128, 256, 3)
    doc.save(world)
    doc.close()
    again, doc = document.open_world(path)
    assert "s3" in again.scenes and again.scenes["s3"].panorama.get().shape == (128, 256, 3)
    doc.close()


def test_save_as_writes_a_consistent_copy_and_continues_there(tmp_path, small_world):
    a, b = tmp_path / "a.world", tmp_path / "b.world"
    doc = document.save_world(small_world, a)
    world, doc = document.open_world(a)  # lazily loaded images must be copied too
    world.update_scene("s1", title="in b only")
    document.save_world(world, b, doc)
    assert doc.path == b
    doc.close()
    wa, da = document.open_world(a)
    wb, db = document.open_world(b)
    assert wa.scenes["s1"].title == "Start" and wb.scenes["s1"].title == "in b only"
    assert np.array_equal(wa.scenes["s3"].panorama.get(), wb.scenes["s3"].panorama.get())
    da.close(), db.close()
    assert sorted(os.listdir(tmp_path)) == ["a.world", "b.world"]


def test_failed_save_leaves_file_unchanged_and_no_temp(tmp_path, small_world, monkeypatch):
    path = tmp_path / "w.world"
    doc = document.save_world(small_world, path)
    before = path.read_bytes()
    small_world.update_scene("s2", panorama=ImageRef(noisy_pano(128)), title="x")

    def boom(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(images, "encode_jpeg", boom)
    with pytest.raises(OSError):
        doc.save(small_world)
    assert path.read_bytes() == before
    with pytest.raises(OSError):
        document.save_world(small_world, tmp_path / "copy.world", doc)
    assert sorted(os.listdir(tmp_path)) == ["w.world"]
    doc.close()


def test_failed_rename_on_create_leaves_nothing(tmp_path, small_world, monkeypatch):
    def fail(*a):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(document.os, "replace", fail)
    with pytest.raises(PermissionError):
        document.save_world(small_world, tmp_path / "new.world")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("content,problem", [
    (b"", "not an Unroll world"),
    (b"hello, I am a text file" * 100, "not an Unroll world"),
    (b"SQLite format 3\x00" + b"\xff" * 5000, "not an Unroll world"),
], ids=["empty", "text", "garbage-sqlite-header"])
def test_bad_files_give_clear_errors_and_are_not_written(tmp_path, content, problem):
    path = tmp_path / "bad.world"
    path.write_bytes(content)
    with pytest.raises(WorldFileError) as err:
        document.open_world(path)
    assert str(path) in str(err.value) and problem in str(err.value)
    assert path.read_bytes() == content
    assert os.listdir(tmp_path) == ["bad.world"]


def test_other_sqlite_file_newer_version_and_damage(tmp_path, small_world):
    other = tmp_path / "other.world"
    c = sqlite3.connect(other)
    c.execute("CREATE TABLE t (x)")
    c.commit(), c.close()
    with pytest.raises(WorldFileError, match="another kind"):
        document.open_world(other)

    newer = tmp_path / "newer.world"
    document.save_world(small_world, newer).close()
    c = sqlite3.connect(newer)
    c.execute("PRAGMA user_version = 99")
    c.commit(), c.close()
    with pytest.raises(WorldFileError, match="newer Unroll"):
        document.open_world(newer)

    damaged = tmp_path / "damaged.world"
    document.save_world(small_world, damaged).close()
    c = sqlite3.connect(damaged)
    c.execute("UPDATE scenes SET lineage = '{\"parent\": NaN}' WHERE id = 's2'")
    c.commit(), c.close()
    with pytest.raises(WorldFileError, match="damaged"):
        document.open_world(damaged)

    blob = tmp_path / "blob.world"
    document.save_world(small_world, blob).close()
    c = sqlite3.connect(blob)
    c.execute("UPDATE images SET data = x'00112233' WHERE scene = 's2' AND kind = 'panorama'")
    c.commit(), c.close()
    world, doc = document.open_world(blob)
    with pytest.raises(WorldFileError, match="s2: its panorama image is damaged"):
        world.scenes["s2"].panorama.get()
    doc.close()

    truncated = tmp_path / "truncated.world"
    data = (tmp_path / "newer.world").read_bytes()
    truncated.write_bytes(data[: len(data) // 3])
    with pytest.raises(WorldFileError):
        world, doc = document.open_world(truncated)
        for s in world.scenes.values():
            s.panorama.get()


def test_missing_file(tmp_path):
    with pytest.raises(WorldFileError, match="no such file"):
        document.open_world(tmp_path / "nope.world")


KILL_CHILD = textwrap.dedent("""
    import sys, numpy as np
    from editor.world import document
    from editor.world.model import World, Scene, ImageRef
    path = sys.argv[1]
    world, doc = document.open_world(path)
    n = int(world.title.split()[-1])
    while True:
        n += 1
        world.set_title(f"generation {n}")
        for sid in list(world.scenes):
            world.update_scene(sid, title=f"{sid} gen {n}")
        # One image changes every generation, a scene comes and goes every other one.
        sid = f"s{1 + n % 3}"
        world.update_scene(sid, panorama=ImageRef(np.full((32, 64, 3), n % 256, np.uint8)))
        if n % 2:
            world.add_scene(Scene(f"x{n}", f"x{n} gen {n}", (0, 0), None, "",
                                  panorama=ImageRef(np.full((32, 64, 3), 7, np.uint8))))
        else:
            for extra in [s for s in world.scenes if s.startswith("x")]:
                world.remove_scene(extra)
        doc.save(world)
        print(n, flush=True)
""")


def test_atomic_save_survives_kill_9_at_random_moments(tmp_path):
    from editor.world.model import World
    path = tmp_path / "kill.world"
    world = World("generation 0")
    for i in range(1, 4):
        world.add_scene(Scene(f"s{i}", f"s{i} gen 0", (0, 0), (i, 0), "",
                              panorama=ImageRef(np.zeros((32, 64, 3), np.uint8))))
    document.save_world(world, path).close()
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    rng = random.Random(7)
    kills = 0
    for attempt in range(25):
        child = subprocess.Popen([sys.executable, "-c", KILL_CHILD, str(path)],
                                 stdout=subprocess.PIPE, env=env, text=True)
        time.sleep(rng.uniform(0.3, 0.9))
        child.send_signal(signal.SIGKILL)
        out = child.communicate()[0].split()
        kills += 1
        last_done = int(out[-1]) if out else None
        world, doc = document.open_world(path)
        assert doc._conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        n = int(world.title.split()[-1])
        if last_done is not None:
            assert n in (last_done, last_done + 1)
        # Never a mix: every scene carries the generation of the title.
        for sid, s in world.scenes.items():
            assert s.title == f"{sid} gen {n}", (s.title, n)
            s.panorama.get()
        assert any(s.startswith("x") for s in world.scenes) == bool(n % 2)
        doc.close()
    assert kills == 25


class FailingConnection:
    """Wraps a connection; the k-th execute/executemany raises a disk I/O error."""

    def __init__(self, conn, fail_at):
        self.conn, self.fail_at, self.calls = conn, fail_at, 0

    def _tick(self, sql):
        self.calls += 1
        if self.calls == self.fail_at and not sql.startswith("ROLLBACK"):
            raise sqlite3.OperationalError("disk I/O error (injected)")

    def execute(self, sql, *args):
        self._tick(sql)
        return self.conn.execute(sql, *args)

    def executemany(self, sql, *args):
        self._tick(sql)
        return self.conn.executemany(sql, *args)

    @property
    def in_transaction(self):
        return self.conn.in_transaction


def test_an_io_error_at_any_step_of_a_save_changes_nothing(tmp_path, small_world):
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    reference = path.read_bytes()
    k = 1
    while True:
        world, doc = document.open_world(path)
        world.update_scene("s2", title="changed", panorama=ImageRef(noisy_pano(128)))
        world.remove_scene("s3")
        failing = FailingConnection(doc._conn, k)
        try:
            doc._save_into(failing, world)
        except sqlite3.OperationalError:
            pass
        else:
            doc.close()
            break  # k is past the last statement: the save went through
        doc.close()
        assert path.read_bytes() == reference, f"failure at statement {k} changed the file"
        again, d = document.open_world(path)
        assert again.scenes["s2"].title != "changed" and "s3" in again.scenes
        d.close()
        k += 1
    assert k > 5  # the save has several statements, and each one was made to fail
    assert sorted(os.listdir(tmp_path)) == ["w.world"]


def test_panoramas_are_stored_compactly_and_imported_files_kept_as_they_are(
        tmp_path, small_world, small_demo_pano):
    import cv2
    from editor.ops import spawn, worlds
    jpeg = tmp_path / "imported.jpg"
    cv2.imwrite(str(jpeg), small_demo_pano, [cv2.IMWRITE_JPEG_QUALITY, 80])
    world = worlds.world_from_image(jpeg)
    spawn.apply_spawn(world, spawn.spawn_scene(world.scenes["s1"].panorama.get(),
                                               spawn.SpawnRequest("s1", 90.0, 0.3)))
    path = tmp_path / "w.world"
    document.save_world(world, path).close()
    with sqlite3.connect(path) as db:
        rows = dict(((s, k), (f, d)) for s, k, f, d in
                    db.execute("SELECT scene, kind, format, data FROM images"))
    db.close()
    assert rows[("s1", "panorama")] == ("jpeg", jpeg.read_bytes())  # the file, byte for byte
    assert rows[("s2", "panorama")][0] == "jpeg"  # generated: JPEG quality 95
    png = images.encode_png(world.scenes["s2"].panorama.get())
    assert len(rows[("s2", "panorama")][1]) < len(png) / 2
    world.set_lossless(True)
    world.update_scene("s2", panorama=ImageRef(world.scenes["s2"].panorama.get().copy()))
    path2 = tmp_path / "lossless.world"
    document.save_world(world, path2).close()
    again, doc = document.open_world(path2)
    assert again.lossless
    assert np.array_equal(again.scenes["s2"].panorama.get(), world.scenes["s2"].panorama.get())
    doc.close()


def test_a_save_only_reads_the_world(tmp_path, small_demo_pano):
    """The document writes the model only while reading a file: a scene made without a
    thumbnail gets one in the file, not in the model, and it is made once, not per save."""
    from editor.world import images
    from editor.world.model import ImageRef, Scene, World
    world = World("W", "")
    world.add_scene(Scene("s1", "One", (0.0, 0.0), (0, 0), panorama=ImageRef(small_demo_pano)))
    path = tmp_path / "w.world"
    doc = document.save_world(world, path)
    assert world.scene("s1").thumbnail is None
    calls = []
    real = images.encode_jpeg
    images.encode_jpeg = lambda *a, **k: calls.append(1) or real(*a, **k)
    try:
        world.title = "Again"
        doc.save(world)
    finally:
        images.encode_jpeg = real
    assert calls == []  # nothing re-encoded: the thumbnail was written once
    doc.close()
    reopened, doc = document.open_world(path)
    assert reopened.scene("s1").thumbnail.get().shape[1] == images.THUMBNAIL_WIDTH
    doc.close()
