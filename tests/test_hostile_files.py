"""Hostile files, second round: a name is the file it names, a world file runs no code,
outputs are regular files, and every bad input is one line (issue 16)."""

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from editor import document

ROOT = Path(__file__).resolve().parent.parent


def unroll(*args, cwd=None, **kwargs):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "editor", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300, **kwargs)


def one_line_error(r, *needles):
    assert r.returncode == 1, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


# -- 1: a world is the file its path names ---------------------------------------------------
@pytest.mark.parametrize("name", ["a#b.world", "a?b.world", "pct%41.world", "sp ace.world",
                                  "q?mode=ro#.world"])
def test_a_world_path_with_uri_characters_is_that_file(tmp_path, small_world, name):
    decoy = tmp_path / name.split("#")[0].split("?")[0]  # what the unquoted URI would open
    decoy2 = tmp_path / "pctA.world"
    target = tmp_path / name
    document.save_world(small_world, target)
    world, doc = document.open_world(target)
    assert len(world.scenes) == 3
    # A save goes into the same file and nothing else appears beside it.
    world.title = "Renamed"
    doc.save(world)
    doc.close()
    assert document.open_world(target)[0].title == "Renamed"
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    assert not decoy2.exists() and (decoy == target or not decoy.exists())


def test_info_of_a_missing_hash_world_creates_nothing(tmp_path):
    r = unroll("info", tmp_path / "my#w.world")
    assert r.returncode == 1 and "no such file" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_add_to_a_hash_world_writes_only_that_world(tmp_path, small_world, small_demo_pano):
    from editor import images
    a, hashed = tmp_path / "a", tmp_path / "a#b.world"
    document.save_world(small_world, a)
    document.save_world(small_world, hashed)
    before = a.read_bytes()
    pano = tmp_path / "p.png"
    images.save_image(pano, small_demo_pano)
    r = unroll("add", hashed, pano, "--at", 5, 5)
    assert r.returncode == 0, r.stderr
    assert a.read_bytes() == before
    assert len(document.open_world(hashed)[0].scenes) == 4


# -- 2: a world file runs no code -------------------------------------------------------------
def _plant(path, sql):
    conn = sqlite3.connect(path)
    conn.executescript(sql)
    conn.close()


@pytest.mark.parametrize("sql, what", [
    ("CREATE TRIGGER wipe AFTER INSERT ON scenes BEGIN DELETE FROM scenes WHERE id != new.id;"
     " END;", "trigger 'wipe'"),
    ("CREATE VIEW v AS SELECT * FROM scenes;", "view 'v'"),
])
def test_a_world_with_sql_of_its_own_is_refused_and_left_alone(tmp_path, small_world, sql, what):
    w = tmp_path / "w.world"
    document.save_world(small_world, w)
    _plant(w, sql)
    before = w.read_bytes()
    with pytest.raises(document.WorldFileError, match="did not write"):
        document.open_world(w)
    r = unroll("spawn", w, "--from", "s1", "--yaw", 180, "--step", 0.3, "--proxy", "floor")
    one_line_error(r, str(w), what)
    assert w.read_bytes() == before


def test_schema_functions_are_not_trusted(tmp_path, small_world):
    """A DEFAULT in the file's own schema may not call functions with side effects."""
    w = tmp_path / "w.world"
    document.save_world(small_world, w)
    conn = document._connect(w, "rw")
    assert conn.execute("PRAGMA trusted_schema").fetchone()[0] == 0
    conn.close()
