"""The depth warp against exact renders of the demo world (which carry their depth)."""

import math

import cv2
import numpy as np
import pytest

from editor.geometry import synth
from editor.geometry.depth_warp import cut_edges, depth_warp
from editor.geometry.equirect import angles, column_yaws, directions, pixel_coords, row_pitches
from editor.warp import WarpParameterError

WIDTH = 512


def truly_hidden(old, new, position):
    """Pixels of the new view whose surface the old viewpoint did not see (the oracle)."""
    h, w = new.depth.shape
    d = directions(column_yaws(w)[None, :], row_pitches(h)[:, None])
    finite = np.isfinite(new.depth)
    p = d * np.where(finite, new.depth, 0)[..., None] + np.array([*position, 0.0])
    u, v = pixel_coords(*angles(p), w, h)
    seen = old.depth[np.clip(np.rint(v).astype(int), 0, h - 1), np.rint(u).astype(int) % w]
    hidden = finite & (seen < np.linalg.norm(p, axis=-1) * 0.97)
    return hidden | (~finite & np.isfinite(old.depth))  # sky revealed behind something


@pytest.fixture(scope="module")
def origin():
    return synth.render_demo(0.0, 0.0, WIDTH)


@pytest.mark.parametrize("yaw, step", [(0.0, 0.4), (90.0, 0.35), (200.0, 0.5), (315.0, 0.2)])
def test_matches_the_render_where_the_surface_was_visible(origin, yaw, step):
    a = math.radians(yaw)
    position = (step * math.cos(a), step * math.sin(a))
    truth = synth.render_demo(*position, WIDTH)
    out = depth_warp(origin.image, origin.depth, yaw, step)
    seen = ~out.holes
    mse = ((out.image.astype(float) - truth.image.astype(float))[seen] ** 2).mean()
    assert 10 * math.log10(255 ** 2 / mse) > 27.0  # (31-34 dB at 1024 wide)
    both = seen & np.isfinite(truth.depth)
    rel = np.abs(out.depth[both] - truth.depth[both]) / truth.depth[both]
    assert np.median(rel) < 0.002 and np.percentile(rel, 95) < 0.02
    # Sky where the truth has sky, away from the sky's outline (a pixel either side).
    sky = np.isinf(truth.depth).astype(np.uint8)
    outline = cv2.morphologyEx(sky, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    away = seen & ~outline
    assert (np.isinf(out.depth[away]) != np.isinf(truth.depth[away])).mean() < 0.006
    # The hole mask is the disocclusion, within two pixels either way.
    hidden = truly_hidden(origin, truth, position)
    near = lambda m: cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # noqa
    core = cv2.erode(hidden.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert (out.holes & near(hidden)).sum() >= 0.8 * out.holes.sum()   # precision
    assert (core & near(out.holes)).sum() >= 0.8 * core.sum()          # recall
    assert np.isnan(out.depth[out.holes]).all() and (out.stretch[out.holes] == 1).all()


def test_no_move_is_the_identity_and_infinity_never_moves(origin):
    out = depth_warp(origin.image, origin.depth, 0.0, 0.0)
    assert not out.holes[2:-2].any()
    assert np.abs(out.image.astype(int) - origin.image.astype(int))[2:-2].mean() < 1.0
    sky = np.full(origin.depth.shape, np.inf, np.float32)
    moved = depth_warp(origin.image, sky, 45.0, 0.6)  # everything at infinity
    assert not moved.holes.any() and np.isinf(moved.depth).all()
    assert np.abs(moved.image.astype(int) - origin.image.astype(int))[2:-2].mean() < 1.0


def test_the_seam_does_not_tear(origin):
    out = depth_warp(origin.image, origin.depth, 180.0, 0.3)  # moving towards the seam
    seam = out.holes[:, [0, -1]].mean()
    assert seam <= out.holes[:, WIDTH // 4].mean() + 0.02


def test_a_grazing_floor_is_not_cut_but_a_step_in_depth_is():
    rows = np.arange(1, 200, dtype=np.float64)
    floor = np.log(0.3 / np.sin(np.radians(rows * 0.05)))[:, None]  # smoothly far
    assert not cut_edges(floor, 0).any()
    wall = np.log(np.where(np.arange(100) < 50, 1.0, 2.0))[:, None]
    assert cut_edges(wall, 0)[49].all() and cut_edges(wall, 0).sum() == 1


@pytest.mark.parametrize("depth, needle", [
    (np.full((64, 64), 1.0, np.float32), "the panorama 128×64"),
    (np.full((64, 128), np.nan, np.float32), "NaN"),
    (np.full((64, 128), -1.0, np.float32), "≤ 0"),
    (np.full((64, 128), 1, np.int32), "floating point"),
])
def test_bad_depth_is_refused_by_name(depth, needle):
    with pytest.raises(WarpParameterError, match=needle):
        depth_warp(np.zeros((64, 128, 3), np.uint8), depth, 0.0, 0.3)


def test_what_a_far_surface_joins_to_the_sky_is_sky_and_step_zero_is_the_input():
    """Found by an adversarial run: kept quads between a far surface and the sky gave
    distances up to 1e27 (a wall instead of sky); a zero step moved pixels near the pole."""
    from editor.geometry import synth
    from editor.geometry.depth_warp import SKY_FROM, depth_warp
    r = synth.render_demo(0.0, 0.0, 512)
    for yaw, step in ((0.0, 0.1), (90.0, 0.3)):
        out = depth_warp(r.image, r.depth, yaw, step)
        finite = out.depth[np.isfinite(out.depth)]
        assert finite.max() < 1e3 < SKY_FROM  # no wall at 1e27 where the sky is
    same = depth_warp(r.image, r.depth, 37.0, 0.0)
    assert np.array_equal(same.image, r.image) and not same.holes.any()
    assert np.array_equal(same.depth, r.depth) and (same.stretch == 1).all()


@pytest.mark.parametrize("shape, dtype", [((1, 2, 3), np.uint8), ((2, 4, 3), np.uint8),
                                          ((8, 16, 3), np.int8), ((8, 16), np.bool_)])
def test_images_the_warp_cannot_take_are_refused_in_one_line(shape, dtype):
    from editor.geometry.depth_warp import depth_warp
    from editor.warp import WarpParameterError
    with pytest.raises(WarpParameterError):
        depth_warp(np.zeros(shape, dtype), np.ones(shape[:2], np.float32), 0.0, 0.2)


def test_the_depth_test_cuts_the_same_at_the_seam_as_anywhere():
    """The panorama has no edge: turning it (rolling its columns) turns the cut with it,
    also for a silhouette that lands on the seam."""
    from editor.geometry.depth_warp import kept_quads
    from editor.geometry.mesh import Grid, kept_halves
    depth = Grid.sample(synth.render_demo(0.0, 0.0, 512).depth, 128).depth
    logd = np.log(depth)
    cut, halves = kept_quads(logd), kept_halves(depth)
    for shift in (1, 2, 37, 128, 255):
        assert np.array_equal(kept_quads(np.roll(logd, shift, axis=1)),
                              np.roll(cut, shift, axis=1)), shift
        assert np.array_equal(kept_halves(np.roll(depth, shift, axis=1)),
                              np.roll(halves, shift, axis=1)), shift
