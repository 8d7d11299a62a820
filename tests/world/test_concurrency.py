"""Two processes on one world: one writer at a time, no lost update, clear refusals."""

import os
import subprocess
import sys

import pytest

from editor.world import document
from editor.world.world_lock import WorldLock, WorldLockedError, lock_path

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def start(*args, **env):
    return subprocess.Popen([sys.executable, "-m", "editor", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=ROOT, **env))


@pytest.fixture
def world_file(tmp_path, small_world):
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    return path


def test_concurrent_spawns_and_a_grow_lose_nothing(world_file):
    before = len(document.open_world(world_file)[0].scenes)
    procs = [start("spawn", world_file, "--from", "s1", "--yaw", yaw, "--step", 0.3,
                   "--backend", "none", UNROLL_LOCK_TIMEOUT="120")
             for yaw in (30, 150, 200, 250)]
    procs.append(start("grow", world_file, "--rings", 1, "--step", 0.3, "--backend", "none",
                       UNROLL_LOCK_TIMEOUT="120"))
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0] * 5, [e for _, e in outs]
    ids = [o.strip() for o, _ in outs[:4]]
    assert len(set(ids)) == 4
    world, doc = document.open_world(world_file)
    doc.close()
    grown = int(outs[4][0].split()[0])
    assert len(world.scenes) == before + 4 + grown and set(ids) <= set(world.scenes)
    assert not lock_path(world_file).exists()  # released and removed at the end


def test_a_second_writer_waits_then_names_the_holder(world_file):
    held = WorldLock(world_file, "Unroll editor").acquire(0)
    try:
        p = start("spawn", world_file, "--from", "s1", "--yaw", 0, "--step", 0.3,
                  "--backend", "none", UNROLL_LOCK_TIMEOUT="0.5")
        out, err = p.communicate(timeout=120)
        assert p.returncode == 1 and out == ""
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        assert str(world_file) in lines[0] and "Unroll editor" in lines[0]
        assert f"pid {os.getpid()}" in lines[0] and "waited 0.5 s" in lines[0]
        with pytest.raises(WorldLockedError):
            WorldLock(world_file).acquire(0)
    finally:
        held.release()
    assert len(document.open_world(world_file)[0].scenes) == 3  # unchanged


def test_a_lock_left_by_a_killed_process_is_no_obstacle(world_file):
    p = subprocess.Popen([sys.executable, "-c", "import sys, time; sys.path.insert(0, sys.argv[1]);"
                          "from editor.world.world_lock import WorldLock;"
                          "WorldLock(sys.argv[2]).acquire(0); print('held', flush=True);"
                          "time.sleep(60)", ROOT, str(world_file)],
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    with pytest.raises(WorldLockedError):
        WorldLock(world_file).acquire(0.2)
    p.kill()
    p.wait()
    p.stdout.close()
    assert lock_path(world_file).exists()  # the file stays; the kernel dropped the lock
    world, doc = document.open_world(world_file, lock=True, timeout=0)
    assert doc.lock is not None and not doc.read_only
    doc.close()


def test_a_save_over_someone_elses_change_is_refused(world_file):
    world_a, doc_a = document.open_world(world_file)
    world_b, doc_b = document.open_world(world_file)
    world_a.update_scene("s2", title="by A")
    doc_a.save(world_a)
    world_b.update_scene("s3", title="by B")
    with pytest.raises(document.WorldFileError, match="changed by another program"):
        doc_b.save(world_b)
    doc_a.save(world_a)  # our own saves never trip the check
    doc_a.close()
    doc_b.close()
    world, doc = document.open_world(world_file)
    doc.close()
    assert world.scenes["s2"].title == "by A" and world.scenes["s3"].title != "by B"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_opens_read_only(world_file):
    os.chmod(world_file.parent, 0o555)
    try:
        world, doc = document.open_world(world_file, lock=True)
        assert doc.read_only and doc.lock is None
        with pytest.raises(document.WorldFileError, match="read-only"):
            doc.save(world)
        doc.close()
    finally:
        os.chmod(world_file.parent, 0o755)


def test_no_room_for_a_lock_file_opens_read_only(world_file, monkeypatch):
    def no_room(*_):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(document, "_take_lock", no_room)
    world, doc = document.open_world(world_file, lock=True)
    assert doc.read_only
    with pytest.raises(document.WorldFileError, match="read-only"):
        doc.save(world)
    doc.close()


def test_save_as_moves_the_lock_to_the_new_file(world_file, tmp_path):
    world, doc = document.open_world(world_file, lock=True, program="test")
    other = tmp_path / "copy.world"
    document.save_world(world, other, doc)
    assert doc.path == other and doc.lock is not None
    WorldLock(world_file).acquire(0).release()  # the old file is free
    with pytest.raises(WorldLockedError):
        WorldLock(other).acquire(0)
    doc.close()
    WorldLock(other).acquire(0).release()


def test_a_planted_symlink_lock_is_refused_and_its_target_untouched(world_file, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    lock_path(world_file).symlink_to(victim)
    p = start("spawn", world_file, "--from", "s1", "--yaw", 0, "--step", 0.3,
              "--backend", "none")
    out, err = p.communicate(timeout=120)
    assert p.returncode == 1 and "not a plain file" in err and len(err.splitlines()) == 1
    assert victim.read_text() == "precious"
    lock_path(world_file).unlink()
    os.mkfifo(lock_path(world_file))
    with pytest.raises(document.WorldFileError, match="not a plain file"):
        document.open_world(world_file, lock=True, timeout=0)


def test_every_name_of_a_world_shares_its_lock(world_file, tmp_path):
    link = tmp_path / "link.world"
    link.symlink_to(world_file)
    world, doc = document.open_world(link, lock=True, timeout=0)
    try:
        with pytest.raises(document.WorldLockedError):
            document.open_world(world_file, lock=True, timeout=0)
    finally:
        doc.close()


@pytest.mark.parametrize("value, expected", [("inf", 10.0), ("nan", 10.0), ("-5", 0.0),
                                             ("1e9", 3600.0), ("abc", 10.0), ("2.5", 2.5)])
def test_the_lock_timeout_is_bounded(monkeypatch, value, expected):
    from editor.world.world_lock import lock_timeout
    monkeypatch.setenv("UNROLL_LOCK_TIMEOUT", value)
    assert lock_timeout() == expected


def test_errors_never_send_control_characters_to_the_terminal(world_file):
    p = start("spawn", world_file, "--from", "a\x1b[2J\nb", "--yaw", 0, "--step", 0.3)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 1 and "\x1b" not in err and len(err.strip().splitlines()) == 1
