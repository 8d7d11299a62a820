"""Fusion against exact renders of the demo world: a new scene made from every scene that
saw the place, occupied places, loops."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from editor.ops import fusion, grow, spawn
from editor.geometry import synth
from editor.world.model import ImageRef, Lineage, Scene, World, WorldError
from editor.restoration.restore import RestoreSettings

WIDTH = 512
CLASSICAL = RestoreSettings(backend="classical")


def render(x, y):
    return synth.render_demo(x, y, WIDTH)


def psnr(a, b, mask=None):
    d = (a.astype(float) - b.astype(float)) ** 2
    return 10 * math.log10(255 ** 2 / (d[mask] if mask is not None else d).mean())


def source(sid, position, with_depth=True):
    r = render(*position)
    return fusion.SourceView(sid, position, ImageRef(r.image),
                             ImageRef(r.depth) if with_depth else None)


def scene_world(*placed) -> World:
    """A world of exact renders: (id, position, cell) each, with their depth."""
    world = World("Fusion", "")
    for sid, position, cell in placed:
        r = render(*position)
        world.add_scene(Scene(sid, sid, position, cell, "", Lineage(source="test"),
                              ImageRef(r.image), depth=ImageRef(r.depth),
                              depth_origin="exact"))
    return world


@pytest.fixture(scope="module")
def north():
    """From (0, 0), 0.4 north; the truth there; the spawn from the parent alone."""
    parent = render(0, 0)
    request = spawn.SpawnRequest("A", 0.0, 0.4, "depth", 0.3, CLASSICAL)
    alone = spawn.spawn_scene(parent.image, request, parent_depth=parent.depth)
    return parent, request, alone, render(0.4, 0.0)


def test_what_the_parent_could_not_see_comes_from_the_scene_that_saw_it(north):
    parent, request, alone, truth = north
    fused = spawn.spawn_scene(parent.image, request, parent_depth=parent.depth,
                              others=(source("C", (0.4, 0.4)),))
    assert alone.holes.mean() > 0.01
    assert fused.holes.mean() < alone.holes.mean() / 3
    seen_by_other = alone.holes & ~fused.holes
    gained = psnr(fused.distorted, truth.image, seen_by_other) - \
        psnr(alone.distorted, truth.image, seen_by_other)
    assert gained > 5.0  # measured 7.9 dB at 1024 px (28.0 against 20.1)
    assert psnr(fused.distorted, truth.image) > psnr(alone.distorted, truth.image) + 0.5
    # The carried depth stays exact where anyone saw.
    finite = np.isfinite(truth.depth) & ~fused.holes
    assert np.median(np.abs(fused.depth[finite] / truth.depth[finite] - 1)) < 0.01
    ids = [s[0] for s in fused.sources]
    assert ids == ["A", "C"] and sum(s[2] for s in fused.sources) == pytest.approx(1, abs=0.02)


@pytest.mark.parametrize("with_depth", [True, False])
def test_fusing_is_never_worse_than_the_parent_alone(north, with_depth):
    parent, request, alone, truth = north
    if not with_depth:  # a world without depth: floor proxies everywhere
        request = spawn.SpawnRequest("A", 0.0, 0.4, "floor", 0.3, CLASSICAL)
        alone = spawn.spawn_scene(parent.image, request)
    for position in [(0.4, 0.4), (0.8, 0.0), (0.0, 0.4)]:
        fused = spawn.spawn_scene(parent.image, request,
                                  parent_depth=parent.depth if with_depth else None,
                                  others=(source("C", position, with_depth),))
        # Where proxies disagree a source is chosen, not blended (no ghost), which may cost
        # a little PSNR against a blend's average; through depth the sources agree.
        allowed = 0.1 if with_depth else 0.5
        assert psnr(fused.distorted, truth.image) >= \
            psnr(alone.distorted, truth.image) - allowed


def test_where_proxies_disagree_one_source_is_taken_not_a_mix(north):
    """No ghosts: two floor-proxy sources that put things in different places are never
    blended into translucent doubles; each pixel is one of them."""
    import cv2
    parent, _, _, truth = north
    request = spawn.SpawnRequest("A", 0.0, 0.4, "floor", 0.3, CLASSICAL)
    other = source("C", (0.8, 0.0), False)
    target = (0.4, 0.0)
    views = [fusion.reproject(fusion.SourceView("A", (0.0, 0.0), ImageRef(parent.image)),
                              target, parent.image.shape, request.warp_settings, parent=True),
             fusion.reproject(other, target, parent.image.shape, request.warp_settings)]
    fused = fusion.fuse(views, 16.0)

    def grey(image):
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(int)
    p, o, r = grey(views[0].image), grey(views[1].image), grey(fused.image)
    disagree = np.abs(p - o) > 40
    assert disagree.mean() > 0.03   # the proxies do disagree here
    mixed = disagree & (np.abs(r - p) > 15) & (np.abs(r - o) > 15)
    assert mixed.sum() / disagree.sum() < 0.05
    from_other = disagree & (np.abs(r - o) <= 15) & (np.abs(r - p) > 15)
    assert from_other.sum() / disagree.sum() > 0.05
    agree = np.abs(p - o) < 10
    blended = fusion.fuse(views[:1], 16.0)
    assert np.abs(r[agree] - grey(blended.image)[agree]).mean() < 8


def test_a_depth_source_outweighs_a_proxy_parent(north):
    parent, _, _, truth = north
    request = spawn.SpawnRequest("A", 0.0, 0.4, "floor", 0.3, CLASSICAL)
    alone = spawn.spawn_scene(parent.image, request)
    fused = spawn.spawn_scene(parent.image, request, others=(source("C", (0.4, 0.4)),))
    assert dict((s[0], s[2]) for s in fused.sources)["C"] > 0.8
    assert psnr(fused.distorted, truth.image) > psnr(alone.distorted, truth.image) + 5


def test_the_nearest_surface_wins():
    """A source that sees past something another shows is there does not count there."""
    shape = (8, 16)
    near = fusion.Reprojection("near", "depth", 0.5, np.zeros(shape + (3,), np.uint8),
                               np.ones(shape, np.float32), np.zeros(shape, bool),
                               np.full(shape, 2.0, np.float32))
    far = fusion.Reprojection("far", "depth", 0.1, np.full(shape + (3,), 200, np.uint8),
                              np.ones(shape, np.float32), np.zeros(shape, bool),
                              np.full(shape, 5.0, np.float32))
    fused = fusion.fuse([near, far], 1 / 16)
    assert (fused.image == 0).all() and np.allclose(fused.depth, 2.0)
    assert [s[2] for s in fused.shares] == [1.0, 0.0]


def test_a_spawn_into_a_place_that_holds_a_scene_is_refused_unless_it_replaces():
    world = scene_world(("s1", (0.0, 0.0), (0, 0)), ("s2", (0.0, 0.4), (1, 0)))
    request = spawn.SpawnRequest("s1", 90.0, 0.4, "depth", 0.3, CLASSICAL, sources="near")
    with pytest.raises(spawn.PlaceTaken, match=r"cell \(1, 0\) already holds “s2”"):
        spawn.prepare_spawn(world, request)
    off_grid = spawn.SpawnRequest("s1", 91.0, 0.4, "depth", 0.3, CLASSICAL)
    with pytest.raises(spawn.PlaceTaken, match="“s2”"):  # 7 mm away is the same place
        spawn.prepare_spawn(world, off_grid)
    with pytest.raises(WorldError, match="stays at “s1” itself") as stays:
        spawn.prepare_spawn(world, spawn.SpawnRequest("s1", 0.0, 0.0, replace=True))
    assert not isinstance(stays.value, spawn.PlaceTaken)  # replacing cannot help there
    job = spawn.prepare_spawn(world, spawn.SpawnRequest("s1", 91.0, 0.4, "depth", 0.3,
                                                        CLASSICAL, sources="near",
                                                        replace=True))
    assert job.replaces == "s2" and job.request.yaw == 90.0  # at s2's own place
    assert [o.id for o in job.others] == []  # never a source of its own new version
    old = world.scene("s2").panorama
    scene = spawn.apply_spawn(world, job.run())
    assert scene.id == "s2" and scene.cell == (1, 0) and len(world.scenes) == 2
    assert scene.panorama is not old and scene.lineage.parent == "s1"
    assert ("s1", "s2") in world.links and ("s2", "s1") in world.links
    assert scene.depth_origin == "exact"  # a given depth outranks a carried one: kept


def test_prepare_gathers_the_scenes_within_two_steps_nearest_first():
    world = scene_world(("s1", (0.0, 0.0), (0, 0)), ("s2", (0.0, 0.4), (1, 0)),
                        ("s3", (0.8, 0.4), (1, -2)), ("s4", (0.4, 1.2), (3, -1)))
    job = spawn.prepare_spawn(world, spawn.SpawnRequest("s1", 0.0, 0.4, "depth", 0.3,
                                                        CLASSICAL, sources="near"))
    # Target (0.4, 0): s2 and s3 are 0.57 away, s4 1.2 (beyond two steps of 0.4).
    assert [o.id for o in job.others] == ["s2", "s3"]
    alone = spawn.prepare_spawn(world, spawn.SpawnRequest("s1", 0.0, 0.4, "depth", 0.3,
                                                          CLASSICAL, sources="parent"))
    assert alone.others == ()
    result = job.run()
    placed = spawn.apply_spawn(world, result)
    assert [s["id"] for s in placed.lineage.sources] == ["s1", "s2", "s3"]
    assert placed.lineage.to_dict()["sources"][0]["geometry"] == "depth"


def test_a_loop_of_four_spawns_ends_consistent_with_its_start():
    """Around a square: s1 → N → E → S, and the last scene, next to s1 again, agrees with
    it as well as the true render there does (fused with s1) — parent-only drifts."""
    step = 0.4

    def loop(sources):
        world = scene_world(("s1", (0.0, 0.0), (0, 0)))
        parent = "s1"
        for yaw in (0.0, 90.0, 180.0):
            job = spawn.prepare_spawn(world, spawn.SpawnRequest(
                parent, yaw, step, "depth", 0.3, CLASSICAL, sources=sources))
            parent = spawn.apply_spawn(world, job.run(), grid_neighbours=True).id
        return world.scene(parent)

    truth = render(0.0, step)
    fused, alone = loop("near"), loop("parent")
    assert fused.position == pytest.approx((0.0, step), abs=1e-6)
    assert "s1" in [s["id"] for s in fused.lineage.sources]
    assert psnr(fused.panorama.get(), truth.image) > psnr(alone.panorama.get(),
                                                          truth.image) + 1.0
    assert fused.holes.get().mean() < alone.holes.get().mean()


def test_grow_fuses_each_new_scene_with_the_scenes_around_it():
    # Steps of 0.35: a rock 0.43 west of the plaza's centre stops a step of 0.4 (the move
    # would walk into it; see tests/geometry/test_clearance.py).
    def grown_world(fuses):
        world = scene_world(("s1", (0.0, 0.0), (0, 0)), ("s2", (0.0, 0.35), (1, 0)))
        grown = list(grow.grow_scenes(world, "s1", 1, 0.35, "auto", 0.3, CLASSICAL,
                                       sources="near", fuses=fuses))
        assert len(grown) == 3  # N, S, W of s1 (E is s2)
        for g in grown:
            scene, pairs = g.placed(world)
            spawn.add_placed(world, scene, pairs)
            ids = [s["id"] for s in scene.lineage.sources]
            assert ids[0] == "s1" and "s2" in ids and len(set(ids)) == len(ids)
        return world, [s["id"] for s in world.scene_at((-1, 0)).lineage.sources]

    # The west scene (0, -0.35) has the north one, made by this grow, within reach: fused
    # when every scene made before counts; not when only earlier rings do (the same ring
    # runs side by side).
    world, west = grown_world("made")
    assert world.scene_at((0, -1)).id in west
    world, west = grown_world("rings")
    assert west == ["s1", "s2"]


def test_lineage_sources_are_checked_when_read(tmp_path):
    from editor.world import document
    world = scene_world(("s1", (0.0, 0.0), (0, 0)))
    lineage = Lineage(parent=None, source="test",
                      sources=({"id": "s9", "geometry": "depth", "share": 0.5},))
    world.update_scene("s1", lineage=lineage)
    path = tmp_path / "w.world"
    document.save_world(world, path)
    again, doc = document.open_world(path)
    doc.close()
    assert again.scene("s1").lineage.sources == lineage.sources
    with pytest.raises(document.WorldFileDamage, match="share"):
        document._lineage_sources([{"id": "x", "geometry": "depth", "share": 7}], "s1")
    with pytest.raises(document.WorldFileDamage, match="exactly id, geometry and share"):
        document._lineage_sources([{"id": "x"}], "s1")
    with pytest.raises(WorldError):
        world.scene("nope")


def test_the_live_preview_fuses_like_the_spawn_and_paints_what_nobody_saw():
    from editor.ops.preview import HOLE_COLOUR, preview_job
    world = scene_world(("s1", (0.0, 0.0), (0, 0)), ("s2", (0.4, 0.4), (1, -1)))
    magenta = np.array(HOLE_COLOUR, np.uint8)

    def holes(sources):
        image = preview_job(world, spawn.SpawnRequest("s1", 0.0, 0.4, "depth", 0.3,
                                                      sources=sources), 256)()
        assert image.shape == (128, 256, 3)
        return (image == magenta).all(axis=2).mean()

    alone, fused = holes("parent"), holes("near")
    assert alone > 0.01 and fused < alone / 3
    # A taken place previews too (the spawn itself asks before replacing).
    taken = preview_job(world, spawn.SpawnRequest("s1", 45.0, 0.4 * math.sqrt(2), "depth",
                                                  0.3, sources="near"), 256)()
    assert taken.shape == (128, 256, 3)


def test_grow_skips_a_place_an_off_grid_scene_holds():
    world = scene_world(("s1", (0.0, 0.0), (0, 0)), ("s9", (0.35, 0.0), None))
    grown = list(grow.grow_scenes(world, "s1", 1, 0.35, "auto", 0.3, CLASSICAL))
    assert sorted(g.step.cell for g in grown) == [(-1, 0), (0, 1), (1, 0)]  # not (0, -1)


def test_a_proxy_the_user_chose_is_every_source_s_geometry():
    world = scene_world(("s1", (0.0, 0.0), (0, 0)), ("s2", (0.4, 0.4), (1, -1)))
    request = spawn.SpawnRequest("s1", 0.0, 0.4, "floor", 0.3, CLASSICAL, sources="near",
                                 depth_sources=False)
    result = spawn.prepare_spawn(world, request).run()
    assert [g for _, g, _ in result.sources] == ["floor", "floor"] and result.depth is None


@st.composite
def reprojections(draw):
    """2–4 random reprojections of one 8×16 view: any mix of depth and proxy sources,
    holes, stretch from 0 to 4, depths from near to the sky."""
    shape = (8, 16)
    count = draw(st.integers(2, 4))
    views = []
    for k in range(count):
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        holes = rng.random(shape) < draw(st.floats(0, 1))
        depth = None
        if draw(st.booleans()):
            depth = np.exp(rng.uniform(-2, 6, shape)).astype(np.float32)
            depth[rng.random(shape) < 0.2] = np.inf
            depth[holes] = np.nan
        views.append(fusion.Reprojection(
            f"s{k}", "depth" if depth is not None else "floor", draw(st.floats(0, 0.95)),
            rng.integers(0, 256, shape + (3,), dtype=np.uint8),
            rng.uniform(0, 4, shape).astype(np.float32), holes, depth))
    return views


@given(reprojections())
def test_fusion_invariants(views):
    fused = fusion.fuse(views, 1 / 16)
    assert fused.image.shape == views[0].image.shape and fused.image.dtype == np.uint8
    assert np.array_equal(fused.holes, np.logical_and.reduce([v.holes for v in views]))
    assert np.isfinite(fused.stretch).all() and (fused.stretch[fused.holes] == 1 / 16).all()
    shares = [s for _, _, s in fused.shares]
    assert all(0 <= s <= 1 for s in shares)
    assert sum(shares) == pytest.approx(1 - fused.holes.mean(), abs=1e-3)
    if fused.depth is not None:
        assert not np.isnan(fused.depth).any() and (fused.depth > 0).all()
    else:
        assert all(v.depth is None for v in views)


@given(st.integers(-50, 50), st.integers(-50, 50))
def test_a_cell_s_place_falls_on_that_cell(col, row):
    from editor.ops import placing
    world = World("Grid", "")
    for sid, position, cell in (("s1", (0.0, 0.0), (0, 0)), ("s2", (0.0, 0.4), (1, 0))):
        world.add_scene(Scene(sid, sid, position, cell, "", Lineage(source="test"),
                              ImageRef(np.zeros((4, 8, 3), np.uint8))))
    world.connect("s1", "s2")
    world.set_grid_spacing(0.4)
    at = placing.cell_position(world, (col, row))
    assert at == pytest.approx((-0.4 * row, 0.4 * col))
    assert placing.cell_at(world, at) == (col, row)
    assert placing.cell_at(world, (at[0] + 0.2, at[1])) is None  # half a step off: off-grid


def test_reheal_of_an_off_grid_scene_makes_a_version_of_that_scene():
    """An off-grid scene due east of its parent, whose east cell holds another scene: the
    new version is the off-grid one's (found by its place, not by the cell)."""
    world = scene_world(("s1", (0.0, 0.0), (0, 0)), ("s2", (0.0, 0.8), (1, 0)),
                        ("s3", (0.0, 0.4), None))
    request = spawn.reheal_request(world, "s3", CLASSICAL, original=True)   # placed scenes
    job = spawn.prepare_spawn(world, request)
    assert job.replaces == "s3" and "s3" not in [o.id for o in job.others]
    old = world.scene("s2").panorama
    spawn.apply_spawn(world, job.run())
    assert world.scene("s2").panorama is old and world.scene("s3").cell is None


def test_an_original_panorama_is_re_healed_only_when_asked(small_world):
    """The root photo (or an imported or added one) is a real image: a re-heal would
    replace it with a synthesis, so it takes asking for."""
    assert spawn.is_original(small_world.scene("s1"))
    assert not spawn.is_original(small_world.scene("s2"))
    with pytest.raises(spawn.OriginalScene, match="original panorama"):
        spawn.reheal_request(small_world, "s1", CLASSICAL)
    request = spawn.reheal_request(small_world, "s1", CLASSICAL, original=True)
    assert request.replace and request.sources == "near"
    spawn.reheal_request(small_world, "s2", CLASSICAL)   # a spawn: no question


def test_a_fused_scene_keeps_its_source_map(small_world, tmp_path):
    """Which source each pixel came from: stored with the scene, through the world file."""
    from editor.world import document
    request = spawn.SpawnRequest("s1", 45.0, 0.3, "floor", None, CLASSICAL, sources="near")
    job = spawn.prepare_spawn(small_world, request)
    assert job.others
    result = job.run()
    scene = spawn.apply_spawn(small_world, result)
    labels = scene.source_map.get()
    assert labels.dtype == np.uint8 and labels.shape == result.panorama.shape[:2]
    used = set(np.unique(labels)) - {0}
    assert used and max(used) <= len(scene.lineage.sources)
    assert 1 in used   # the parent, chiefly
    path = tmp_path / "w.world"
    document.save_world(small_world, path).close()
    again, doc = document.open_world(path)
    try:
        assert np.array_equal(again.scene(scene.id).source_map.get(), labels)
        assert again.scene("s2").source_map is None   # spawned from its parent alone
    finally:
        doc.close()
