"""Growing side by side: the plan decides what each spawn fuses, so any number of workers
(processes here, Ray tasks) makes the same world; the owner alone places, in the plan's
order; a failed task is tried again, then reported with its cell; a grow resumes."""

import functools
import os
from pathlib import Path

import numpy as np
import pytest

from editor.ops import grow_plan, grow_runner, spawn
from editor.ops.model_files import ModelFile, ModelMismatch, digest, verified
from editor.ops.worlds import demo_world
from editor.restoration.restore import RestoreSettings

WIDTH = 256
CLASSICAL = RestoreSettings(backend="classical")


@pytest.fixture(scope="module")
def demo():
    return demo_world(WIDTH, title="Parallel")


def schedule(world, rings=2, **kwargs):
    return grow_plan.GrowSchedule(world, world.start, rings, 0.35, "auto", None, CLASSICAL,
                                  "near", **kwargs)


def grown_world(demo, executor, rings=2, stop_after=None):
    """The demo world grown `rings` around its start by `executor`; the report."""
    world = demo.copy_structure()
    placed = []

    def place(grown):
        spawn.add_placed(world, *grown.placed(world))
        placed.append(grown.step.cell)
        if stop_after is not None and len(placed) == stop_after:
            raise KeyboardInterrupt   # as a Ctrl+C would, between two scenes
    report = grow_runner.run_grow(schedule(world, rings), executor, place)
    return world, report


def panoramas(world):
    return {s.cell: (s.id, s.panorama.get(), tuple(x["id"] for x in s.lineage.sources))
            for s in world.scenes.values()}


def same_world(a, b):
    pa, pb = panoramas(a), panoramas(b)
    assert pa.keys() == pb.keys()
    for cell in pa:
        (ia, xa, sa), (ib, xb, sb) = pa[cell], pb[cell]
        assert (ia, sa) == (ib, sb), cell
        assert np.array_equal(xa, xb), cell   # a deterministic backend: bit-identical
    assert set(a.links) == set(b.links)


@pytest.fixture(scope="module")
def sequential(demo):
    return grown_world(demo, grow_runner.InlineExecutor())


def test_the_plan_waits_only_for_earlier_rings_within_reach(demo):
    cells = {p.step.cell: p for p in grow_plan.plan_cells(demo, "s1", 2, 0.35, "near")}
    assert len(cells) == 12
    for p in cells.values():
        assert all(cells[c].step.ring < p.step.ring for c in p.waits_for)
    # A ring-2 diagonal waits for both ring-1 cells beside it (its parent first); a ring-1
    # cell for nothing the grow makes: the four run side by side.
    assert cells[(1, 1)].waits_for[0] == cells[(1, 1)].step.parent_cell
    assert set(cells[(1, 1)].waits_for) == {(1, 0), (0, 1)}
    assert all(cells[c].waits_for == () for c in [(1, 0), (0, 1), (-1, 0), (0, -1)])
    made = {p.step.cell: p for p in grow_plan.plan_cells(demo, "s1", 2, 0.35, "near", "made")}
    assert (1, 0) in made[(-1, 0)].waits_for or (-1, 0) in made[(1, 0)].waits_for


def test_two_worker_processes_make_the_same_world_as_one(demo, sequential):
    world, report = sequential
    # A rock two cells west stops the step there (tests/geometry/test_clearance.py).
    assert report.blocked == ["@-2,0: a surface 0.08 ahead of its parent's place "
                              "(at most 0.05)"]
    assert report.made == 11 and not report.failed and len(world.scenes) == 12
    parallel, report2 = grown_world(demo, grow_runner.ProcessExecutor(2))
    assert report2.made == 11 and report2.blocked == report.blocked
    same_world(world, parallel)


def test_an_interrupted_grow_resumes(demo, sequential):
    world = demo.copy_structure()
    with pytest.raises(KeyboardInterrupt):
        def place(grown):
            spawn.add_placed(world, *grown.placed(world))
            if len(world.scenes) == 6:
                raise KeyboardInterrupt
        grow_runner.run_grow(schedule(world), grow_runner.ProcessExecutor(2), place)
    assert len(world.scenes) == 6   # what was placed stays placed
    before = panoramas(world)
    again = schedule(world)
    assert again.total == 7         # the rest
    grow_runner.run_grow(again, grow_runner.InlineExecutor(),
                         lambda g: spawn.add_placed(world, *g.placed(world)))
    whole = panoramas(sequential[0])
    assert panoramas(world).keys() == whole.keys()
    # Those placed before are the uninterrupted grow's (the rest fuse them as scenes that
    # were there: the plan of the rerun).
    for cell, (sid, image, sources) in before.items():
        assert sid == whole[cell][0] and np.array_equal(image, whole[cell][1])


def flaky(marks: str, once: tuple, always: tuple, task):
    """A task that fails the first time for the cell `once` and every time for `always`."""
    mark = Path(marks) / f"{task.cell[0]}_{task.cell[1]}"
    if task.cell == always or task.cell == once and not mark.exists():
        mark.touch()
        raise RuntimeError(f"the backend fell over at {task.cell}")
    return grow_plan.run_task(task)


def test_a_failed_task_is_tried_again_then_reported_with_its_cell(demo, tmp_path):
    fn = functools.partial(flaky, str(tmp_path), (0, -1), (1, 0))
    world, report = grown_world(demo, grow_runner.ProcessExecutor(2, fn))
    assert report.failed == [((1, 0), "the backend fell over at (1, 0)")]
    assert report.failures() == ["@1,0: the backend fell over at (1, 0)"]
    # (0, -1) failed once and made it; (1, 0) and the cells grown from it did not.
    beyond = [p.step.cell for p in grow_plan.plan_cells(demo, "s1", 2, 0.35, "near")
              if p.step.parent_cell == (1, 0)]
    assert sorted(beyond) == [(1, 1), (2, 0)]
    assert world.scene_at((0, -1)) is not None and world.scene_at((1, 0)) is None
    assert all(world.scene_at(c) is None for c in beyond)
    assert report.made == 8 and len(world.scenes) == 9   # and not the rock's cell (above)


def test_a_worker_checks_the_model_file_it_loads(tmp_path):
    model = tmp_path / "m.onnx"
    model.write_bytes(b"weights")
    settings = RestoreSettings(backend="learned", model=str(model))
    good = ModelFile(str(model), digest(model))
    assert verified((good,), settings) is settings
    with pytest.raises(ModelMismatch, match="not the model the grow started with"):
        verified((ModelFile(str(model), "0" * 64),), settings)
    # A node without the path gets the bytes from the cluster's store, checked, cached.
    os.environ["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    try:
        gone = ModelFile(str(tmp_path / "elsewhere.onnx"), good.sha256, blob=lambda: b"weights")
        moved = verified((gone,), settings)
        assert Path(moved.model).read_bytes() == b"weights" and good.sha256 in moved.model
        with pytest.raises(ModelMismatch, match="copy from the cluster"):
            verified((ModelFile(str(tmp_path / "x.onnx"), "1" * 64, blob=lambda: b"?"),),
                     settings)
    finally:
        del os.environ["XDG_CACHE_HOME"]


def test_ray_tasks_make_the_same_world(demo, sequential):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    from editor.ops.grow_ray import RayExecutor
    world, report = grown_world(demo, RayExecutor("local", 2, settings=CLASSICAL))
    assert report.made == 11
    same_world(world, sequential[0])


def test_without_ray_the_error_names_the_install_command(monkeypatch):
    import sys
    from editor.ops import grow_ray
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(grow_ray.RayMissing, match=r"pip install -e '\.\[ray\]'"):
        grow_ray.import_ray()


def dies_once(marks: str, cell: tuple, task):
    """A worker process that ends abruptly (as the kernel's out-of-memory killer ends it)
    the first time it spawns `cell`."""
    mark = Path(marks) / "died"
    if task.cell == cell and not mark.exists():
        mark.touch()
        os._exit(9)
    return grow_plan.run_task(task)


def test_a_worker_that_dies_is_replaced_and_its_cell_tried_again(demo, sequential, tmp_path):
    fn = functools.partial(dies_once, str(tmp_path), (0, 1))
    world, report = grown_world(demo, grow_runner.ProcessExecutor(2, fn))
    assert (tmp_path / "died").exists() and not report.failed
    same_world(world, sequential[0])
