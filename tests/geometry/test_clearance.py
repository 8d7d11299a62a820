"""A move never enters a surface: the free distance along a move, from the parent's depth."""

import math

import numpy as np
import pytest

from editor.geometry.clearance import BODY, obstacle_ahead


def wall_world(distance, yaw_deg=0.0, width=512):
    """Depth of a room whose only obstacle is a wall `distance` ahead towards `yaw_deg`
    (a plane across the move), a floor 0.5 below, the sky elsewhere."""
    from editor.geometry.equirect import column_yaws, directions, row_pitches
    h = width // 2
    dirs = directions(column_yaws(width)[None, :], row_pitches(h)[:, None])
    u = np.array([math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg)), 0.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        to_wall = np.where(dirs @ u > 1e-6, distance / (dirs @ u), np.inf)
        to_floor = np.where(dirs[..., 2] < -1e-6, -0.5 / dirs[..., 2], np.inf)
    return np.minimum(to_wall, to_floor).astype(np.float32)


@pytest.mark.parametrize("yaw", [0.0, 90.0, 217.0])
def test_the_wall_ahead_is_found_at_its_distance(yaw):
    depth = wall_world(0.4, yaw)
    ahead = obstacle_ahead(depth, yaw, 0.5)
    assert ahead is not None and ahead.distance == pytest.approx(0.4, abs=0.01)
    assert ahead.free == pytest.approx(0.4 - BODY, abs=0.01)
    assert abs((ahead.yaw - yaw + 180) % 360 - 180) < 5
    # Turned away from it: the floor alone never blocks.
    assert obstacle_ahead(depth, yaw + 180, 0.5) is None


def test_a_spawn_into_the_demos_rock_is_refused_and_a_short_one_is_not(tmp_path):
    from editor.ops import spawn, worlds
    world = worlds.demo_world(512, supersample=1)
    ahead = obstacle_ahead(world.scene("s1").depth.get(), 270.0, world.camera_height)
    assert ahead is not None and 0.2 < ahead.distance < 0.8
    far = spawn.SpawnRequest("s1", 270.0, ahead.distance + 0.05, "depth")
    with pytest.raises(spawn.PathBlocked, match=r"walks into a surface 0\.\d\d ahead"):
        spawn.prepare_spawn(world, far)
    near = spawn.SpawnRequest("s1", 270.0, ahead.free * 0.8, "depth")
    spawn.prepare_spawn(world, near)   # no error

    from editor.cli.commands import run
    from editor.world import document
    path = tmp_path / "w.world"
    document.save_world(world, path).close()
    assert run(["spawn", str(path), "--from", "s1", "--yaw", "270",
                "--step", f"{ahead.distance + 0.05:.3f}", "--backend", "none"]) == 1


def test_grow_skips_a_cell_behind_a_surface_and_says_so(tmp_path, capsys):
    from editor.cli.commands import run
    from editor.ops import worlds
    from editor.world import document
    world = worlds.demo_world(256, supersample=1)
    path = tmp_path / "w.world"
    document.save_world(world, path).close()
    assert run(["grow", str(path), "--rings", "1", "--step", "0.6", "--backend",
                "none"]) == 0
    captured = capsys.readouterr()
    assert "skipped" in captured.err and "a surface" in captured.err
    assert "skipped: a surface in the way" in captured.out


@pytest.mark.parametrize("told", [0.2, 0.3, 0.8])
def test_the_floor_is_the_depths_own_whatever_height_the_world_says(told):
    """A world whose camera height disagrees with its depth (estimated depth, a hand-set
    height) must not turn its floor into a wall at the camera's feet."""
    depth = wall_world(0.4, 0.0)            # its floor is 0.5 below
    assert obstacle_ahead(depth, 180.0, told) is None
    ahead = obstacle_ahead(depth, 0.0, told)
    assert ahead is not None and ahead.distance == pytest.approx(0.4, abs=0.01)


def test_points_pushed_under_the_floor_come_back_onto_it():
    from editor.geometry.clearance import floor_height, onto_the_floor
    depth = wall_world(0.4, 0.0)            # floor 0.5 below
    assert floor_height(depth) == pytest.approx(-0.5, abs=1e-3)
    sunk = depth.copy()
    sunk[-40:, 100:140] *= 1.5              # a completion that went under the ground
    fixed = onto_the_floor(sunk)
    assert np.allclose(fixed, depth, rtol=1e-4, equal_nan=True)
    assert onto_the_floor(depth) is depth   # nothing under: unchanged


def test_a_spawns_carried_depth_has_nothing_under_the_floor():
    from editor.geometry import synth
    from editor.geometry.clearance import floor_height
    from editor.geometry.equirect import row_pitches
    from editor.ops import spawn
    render = synth.render_demo(0.0, 0.0, 256, supersample=1)
    request = spawn.SpawnRequest("s1", 0.0, 0.3, "depth",
                                 settings=spawn.RestoreSettings(backend="none"))
    result = spawn.spawn_scene(render.image, request, parent_depth=render.depth)
    floor = floor_height(render.depth)
    heights = result.depth * np.sin(np.radians(row_pitches(256 // 2)))[:, None]
    finite = np.isfinite(heights)
    assert (heights[finite] >= floor * 1.03).all()


def test_the_clearance_all_around_is_obstacle_aheads_answer_for_every_degree():
    from editor.geometry.clearance import clearance
    depth = wall_world(0.4, 30.0)
    around = clearance(depth, 0.5)
    assert around.distances.shape == (360,)
    for yaw in range(0, 360, 7):
        ahead = obstacle_ahead(depth, float(yaw), 0.5)
        if ahead is None:
            assert np.isinf(around.distances[yaw])
        else:
            assert around.distances[yaw] == pytest.approx(ahead.distance, rel=1e-5)
    assert around.distance(30.0) == pytest.approx(0.4, abs=0.01)
    assert around.free(30.4) == pytest.approx(0.4 - BODY, abs=0.01)
    assert np.isinf(around.distance(210.0)) and np.isinf(around.free(210.0))
    assert (around.frees >= 0).all()
