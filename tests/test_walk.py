"""Walking transition frames against the ground truth of the proxy world."""

import math

import numpy as np
import pytest

from editor import synth, walk
from editor.perspective import perspective_view, view_directions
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
