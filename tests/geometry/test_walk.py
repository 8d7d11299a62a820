"""Walking transition frames against the ground truth of the proxy world."""

import math

import numpy as np
import pytest

from editor.geometry import synth, walk
from editor.geometry.perspective import perspective_view, view_directions
from editor.warp import Proxy


@pytest.mark.parametrize("height", [None, 0.3])
def test_walk_frames_match_the_true_view_from_between(height):
    width = 512
    yaw, dist = 60.0, 0.4
    a = synth.render_proxy_world(0, 0, width, height).image
    bx, by = dist * math.cos(math.radians(yaw)), dist * math.sin(math.radians(yaw))
    b = synth.render_proxy_world(bx, by, width, height).image
    proxy = Proxy.make("floor", height) if height else Proxy.make()
    rays = view_directions(50.0, -15.0, 90.0, 160, 120)
    plan = walk.plan_walk(a, b, rays, yaw, dist, proxy, proxy)
    for t in (0.0, 0.15, 0.9, 1.0):   # before and after the cross-fade: one scene's geometry
        s = walk.smoothstep(t)
        truth = synth.render_proxy_world(s * bx, s * by, width, height).image
        expected = perspective_view(truth, 50.0, -15.0, 90.0, 160, 120)
        err = np.abs(walk.walk_frame(plan, t).astype(float) - expected)
        assert np.median(err) < 2.0, t
    assert np.array_equal(walk.walk_frame(plan, 0.0).shape, (120, 160, 3))


def test_walk_cross_fades_and_stays_inside_the_sphere():
    a = np.zeros((64, 128, 3), np.uint8)
    b = np.full((64, 128, 3), 200, np.uint8)
    rays = view_directions(0, 0, 90, 32, 24)
    plan = walk.plan_walk(a, b, rays, 0.0, 5.0)  # a far link is clamped
    assert math.hypot(*plan.displacement) == pytest.approx(walk.MAX_OFFSET)
    mids = [walk.walk_frame(plan, t).mean() for t in np.linspace(0, 1, 11)]
    assert mids[0] == 0 and mids[-1] == 200
    assert all(x <= y + 1e-6 for x, y in zip(mids, mids[1:]))


def _demo_pair(width, yaw, dist):
    a = synth.render_demo(0, 0, width)
    bx, by = dist * math.cos(math.radians(yaw)), dist * math.sin(math.radians(yaw))
    return a, synth.render_demo(bx, by, width), (bx, by)


def _psnr(x, y):
    return 10 * math.log10(255 ** 2 / np.mean((x.astype(float) - y) ** 2))


def test_walking_through_depth_shows_the_parallax_the_floor_proxy_misses():
    """On the demo world (exact depth), frames of a walk through the depth mesh are closer
    to the true view from between the scenes than frames through the floor proxy."""
    width, yaw, dist = 512, 30.0, 0.4
    a, b, (bx, by) = _demo_pair(width, yaw, dist)
    floor = Proxy.make("floor", 0.3)
    for view_yaw, view_pitch in [(30, -20), (-60, 0), (120, -10)]:
        rays = view_directions(view_yaw, view_pitch, 90.0, 200, 150)
        through_depth = walk.plan_walk(a.image, b.image, rays, yaw, dist,
                                       walk.DepthSurface.of(a.depth),
                                       walk.DepthSurface.of(b.depth))
        through_floor = walk.plan_walk(a.image, b.image, rays, yaw, dist, floor, floor)
        for t in (0.2, 0.95):
            s = walk.smoothstep(t)
            truth = perspective_view(synth.render_demo(s * bx, s * by, width).image,
                                     view_yaw, view_pitch, 90.0, 200, 150)
            depth_db = _psnr(walk.walk_frame(through_depth, t), truth)
            floor_db = _psnr(walk.walk_frame(through_floor, t), truth)
            assert depth_db > 28.0 and depth_db > floor_db - 0.5, (view_yaw, t)
        s = walk.smoothstep(0.2)
        truth = perspective_view(synth.render_demo(s * bx, s * by, width).image,
                                 view_yaw, view_pitch, 90.0, 200, 150)
        assert _psnr(walk.walk_frame(through_depth, 0.2), truth) > \
            _psnr(walk.walk_frame(through_floor, 0.2), truth) + 0.5


def test_a_depth_walk_may_go_the_whole_link_and_the_sky_stays_put():
    depth = np.full((64, 128), np.inf, np.float32)
    depth[40:] = 2.0  # sky above, something at 2 below
    pano = np.zeros((64, 128, 3), np.uint8)
    surface = walk.DepthSurface.of(depth)
    rays = view_directions(0, 30, 60, 32, 24)
    plan = walk.plan_walk(pano, pano, rays, 0.0, 1.5, surface, surface)
    assert math.hypot(*plan.displacement) == pytest.approx(1.5)  # no unit-sphere clamp
    dx, dy, dz = plan.rays
    px, py, pz = walk.trace_depth(dx, dy, dz, 1.5, 0.0, surface)
    n = np.sqrt(px * px + py * py + pz * pz)
    # Looking up into the sky from anywhere: the same directions (at infinity).
    assert np.allclose(px / n, dx, atol=1e-3) and np.allclose(pz / n, dz, atol=1e-3)
