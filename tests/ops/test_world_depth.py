"""Depth for a whole world: estimates aligned to the neighbours' depth (ops.world_depth) and
`unroll depth W.world --all` end to end with a tiny model."""

import json

import numpy as np
import pytest

from editor.geometry import synth
from editor.ops import placing, spawn, world_depth, worlds
from editor.world.model import ImageRef, WorldError

WIDTH = 256
POSITIONS = [(0.35, 0.0), (0.0, 0.35), (0.35, 0.35)]


@pytest.fixture(scope="module")
def renders():
    return [synth.render_demo(x, y, WIDTH) for x, y in [(0.0, 0.0)] + POSITIONS]


def known_world(renders, depth_for_all=False):
    """The demo plaza seen from four places: s1 with its exact depth, the others without
    (or with it, to compare against)."""
    world = worlds.world_from_panorama(renders[0].image, "Plaza", "", "test", "Plaza")
    world.update_scene("s1", depth=ImageRef(renders[0].depth), depth_origin="exact")
    for (x, y), r in zip(POSITIONS, renders[1:]):
        scene, pairs = placing.place_known(world, r.image, (x, y), f"at {x},{y}", "test",
                                           r.depth if depth_for_all else None)
        spawn.add_placed(world, scene, pairs)
    return world


def like_a_model(depth, scale, shift):
    """What a monocular model gets wrong: an unknown affine of disparity (sky stays sky)."""
    with np.errstate(divide="ignore"):
        return np.where(np.isfinite(depth), 1.0 / (scale / depth + shift), np.inf) \
            .astype(np.float32)


def relative_error(depth, truth):
    ok = np.isfinite(depth) & np.isfinite(truth) & (truth < 3)
    return float(np.median(np.abs(depth[ok] - truth[ok]) / truth[ok]))


def test_an_estimate_is_aligned_to_its_neighbours_depth(renders):
    world = known_world(renders)
    truth = renders[1].depth
    raw = like_a_model(truth, 1.6, -0.15)
    result = world_depth.align(world, "s2", raw, world.camera_height)
    assert result.references == ["s1"]
    assert result.before > 0.15                      # as estimated: far from its neighbour
    assert result.after < 0.03                       # aligned: within a few per cent
    assert relative_error(result.depth, truth) < 0.03 < relative_error(raw, truth)
    assert result.scale == pytest.approx(1 / 1.6, rel=0.1)
    assert np.isinf(result.depth[np.isinf(truth)]).all()   # sky stays sky


def test_later_scenes_align_to_earlier_estimates_too(renders):
    world = known_world(renders)
    order = world_depth.plan(world)
    assert order[0] in ("s2", "s3") and order[-1] == "s4"   # (0.35, 0.35) is farthest
    done = {}
    for sid, (scale, shift) in zip(order, [(1.6, -0.15), (0.7, 0.2), (1.3, 0.1)]):
        index = [s.id for s in world.scenes.values()].index(sid)
        raw = like_a_model(renders[index].depth, scale, shift)
        result = world_depth.align(world, sid, raw, world.camera_height, done)
        done[sid] = result.depth
        assert result.after < 0.04, (sid, result.after)
        assert relative_error(result.depth, renders[index].depth) < 0.04
    assert "s2" in result.references or "s3" in result.references


def test_without_a_neighbour_the_floor_scale_stands(renders):
    world = worlds.world_from_panorama(renders[0].image, "Plaza", "", "test", "Plaza")
    raw = like_a_model(renders[0].depth, 1.0, 0.0)
    result = world_depth.align(world, "s1", raw, world.camera_height)
    assert result.references == [] and result.after is None
    assert result.depth is raw


def test_plan_keeps_given_depth(renders):
    world = known_world(renders)
    assert world_depth.plan(world, ["s2"]) == ["s2"]
    with pytest.raises(WorldError, match="'s1' has exact depth"):
        world_depth.plan(world, ["s1"], replace_depth=True)
    with pytest.raises(WorldError, match="no scene"):
        world_depth.plan(world, ["s99"])


@pytest.mark.parametrize("shuffle", [False])
def test_unroll_depth_all_estimates_every_scene_and_info_shows_the_agreement(
        renders, tmp_path, capsys, shuffle):
    pytest.importorskip("onnx")
    from editor.cli.commands import run
    from editor.world import document
    from tiny_depth import oracle_model
    world = known_world(renders)
    path = tmp_path / "w.world"
    document.save_world(world, path).close()
    model = oracle_model(tmp_path / "tiny.onnx")

    assert run(["depth", str(path), "--all", "--model", str(model)]) == 0
    out = capsys.readouterr().out
    assert all(f"s{k}: " in out for k in (2, 3, 4)) and "s1:" not in out
    assert run(["info", str(path), "--json"]) == 0
    info = {s["id"]: s for s in json.loads(capsys.readouterr().out)["scenes"]}
    assert info["s1"]["depth"] == "exact" and info["s1"]["depth_check"] is None
    for sid in ("s2", "s3", "s4"):
        assert info[sid]["depth"] == "estimated"
        check = info[sid]["depth_check"]
        assert check["model"] == "tiny.onnx" and "s1" in check["references"]
        assert isinstance(check["disagreement"], float)
    assert run(["info", str(path)]) == 0
    out = capsys.readouterr().out
    for sid in ("s2", "s3", "s4"):   # the tiny model at 256 px is far off: some are flagged
        said = "disagrees with its neighbours: " if world_depth.flagged(info[sid]["depth_check"]) \
            else "agrees with s"
        assert f"depth estimated: {said}" in out

    # Again: nothing left to do; --replace estimates the estimated ones, never s1.
    assert run(["depth", str(path), "--all", "--model", str(model)]) == 0
    assert "every scene has depth" in capsys.readouterr().out
    assert run(["depth", str(path), "--scene", "s1", "--replace", "--model", str(model)]) == 1
    assert "'s1' has exact depth" in capsys.readouterr().err
    assert run(["depth", str(path), "--all", "--replace", "--model", str(model)]) == 0
    assert "s1:" not in capsys.readouterr().out


def test_unroll_depth_of_a_world_needs_a_model_and_a_choice(renders, tmp_path, capsys,
                                                           monkeypatch):
    from editor.cli.commands import run
    from editor.world import document
    monkeypatch.delenv("UNROLL_DEPTH_MODEL", raising=False)
    path = tmp_path / "w.world"
    document.save_world(known_world(renders), path).close()
    assert run(["depth", str(path), "--all"]) == 1
    assert "no depth model" in capsys.readouterr().err
    assert run(["depth", str(path), "--model", "x.onnx"]) == 1
    assert "--all" in capsys.readouterr().err
    assert run(["depth", str(path), "--all", "--model", "not-installed"]) == 1
    assert "'not-installed' is neither an installed model nor a file" in \
        capsys.readouterr().err


def grown_world(width=256):
    """The demo world grown one ring through its exact depth (5 scenes, carried depth)."""
    from editor.ops import grow, spawn, worlds
    world = worlds.demo_world(width, supersample=1)
    for g in grow.grow_scenes(world, "s1", 1, 0.35, "depth",
                              settings=spawn.RestoreSettings(backend="none")):
        spawn.add_placed(world, *g.placed(world))
    return world


def test_a_scene_whose_depth_is_scaled_wrong_is_flagged_and_an_exact_one_is_not():
    world = grown_world()
    for sid in world.scenes:
        check = world_depth.record(world, sid)
        assert check["disagreement"] is not None and check["disagreement"] < 0.02, sid
        assert world_depth.flagged(world.scene(sid).lineage.depth_check) is None
    wrong = world.scene("s3").depth.get() * 1.3       # a scale the model got wrong
    world.update_scene("s3", depth=ImageRef(wrong.astype(np.float32)))
    assert world_depth.flagged(world_depth.record(world, "s3")) == pytest.approx(0.3, abs=0.03)
    # Its neighbours are not made to look wrong by it (the median over their neighbours).
    assert world_depth.flagged(world_depth.record(world, "s1")) is None
    assert world_depth.measure(world, "s1")["references"] == ["s2", "s3", "s4", "s5"]


def test_unroll_depth_check_measures_every_scene_and_info_flags_the_wrong_one(tmp_path,
                                                                             capsys):
    from editor.cli.commands import run
    from editor.world import document
    world = grown_world()
    world.update_scene("s3", depth=ImageRef((world.scene("s3").depth.get() * 1.3)
                                            .astype(np.float32)))
    path = tmp_path / "w.world"
    document.save_world(world, path).close()
    assert run(["depth", str(path), "--check"]) == 0
    captured = capsys.readouterr()
    assert "s1: agrees with s2, s3, s4, s5 within" in captured.out
    assert "s3: disagrees with its neighbours: 3" in captured.out
    assert "1 scene(s) disagree with their neighbours by more than 10 %" in captured.err
    assert run(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "depth carried: disagrees with its neighbours: 3" in out
    assert run(["info", str(path), "--json"]) == 0
    scenes = {s["id"]: s for s in json.loads(capsys.readouterr().out)["scenes"]}
    assert scenes["s3"]["depth_disagrees"] and not scenes["s1"]["depth_disagrees"]
    assert scenes["s1"]["depth_check"]["references"] == ["s2", "s3", "s4", "s5"]
    assert run(["depth", str(path), "--check", "--model", "x.onnx"]) == 1


def test_a_spawn_on_the_command_line_checks_its_carried_depth(tmp_path):
    from editor.cli.commands import run
    from editor.ops import worlds
    from editor.world import document
    path = tmp_path / "w.world"
    document.save_world(worlds.demo_world(256, supersample=1), path).close()
    assert run(["spawn", str(path), "--from", "s1", "--yaw", "0", "--step", "0.3",
                "--backend", "none"]) == 0
    world, doc = document.open_world(path)
    check = world.scene("s2").lineage.depth_check
    doc.close()
    assert check["references"] == ["s1"] and check["disagreement"] < 0.02


def test_a_spawn_on_the_command_line_stands_when_its_depth_cannot_be_checked(
        tmp_path, capsys, monkeypatch):
    from editor.base.errors import WorldFileError
    from editor.cli.commands import run
    from editor.world import document

    def unreadable(*args, **kwargs):
        raise WorldFileError("w.world", "the depth of s1 is damaged")

    monkeypatch.setattr(world_depth, "record", unreadable)
    path = tmp_path / "w.world"
    document.save_world(worlds.demo_world(256, supersample=1), path).close()
    assert run(["spawn", str(path), "--from", "s1", "--yaw", "0", "--step", "0.3",
                "--backend", "none"]) == 0
    assert "warning: s2's depth was not checked: w.world: the depth of s1 is damaged" in \
        capsys.readouterr().err
