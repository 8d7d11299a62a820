"""The procedural demo world: the ray caster's culling and the demo world's antialiasing."""

import cv2
import numpy as np
import pytest

from editor.geometry import synth
from editor.ops import worlds


def _everything(world, *args):
    return tuple(tuple(range(len(o))) for o in (world.pillars, world.boxes, world.rocks))


@pytest.mark.parametrize("seed,inside", [(0, False), (3, False), (0, True)])
def test_culling_changes_no_pixel(monkeypatch, seed, inside):
    """The cone and shadow culls only skip objects no ray can hit: renders are identical."""
    world = synth.DemoWorld.generate(seed)
    x, y = 0.35, -0.2
    if inside:  # the eye inside a pillar's bounding sphere, where no cone can exclude it
        p = world.pillars[0]
        x, y = p.x + 2 * p.radius, p.y
    culled = synth.render_demo(x, y, 192, seed=seed, supersample=2)
    monkeypatch.setattr(synth, "_cull_view", _everything)
    monkeypatch.setattr(synth, "_cull_sun", _everything)
    full = synth.render_demo(x, y, 192, seed=seed, supersample=2)
    assert (full.label != synth.SKY).mean() > 0.4  # objects and floor are in view
    for field in ("image", "depth", "label"):
        assert np.array_equal(getattr(culled, field), getattr(full, field)), field


def test_the_demo_world_is_antialiased():
    """Its outlines are near the true pixel averages (a 4×4-ray render), unlike 1 ray a pixel."""
    width = 256
    world = worlds.demo_world(width)
    pano = world.scenes[world.start].panorama.get().astype(float)
    sharp = synth.render_demo(0, 0, width, supersample=1)
    fine = synth.render_demo(0, 0, width, supersample=4).image.astype(float)
    outline = cv2.morphologyEx(sharp.label, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    assert outline.sum() > 500
    err = np.abs(pano - fine).mean(-1)
    err_sharp = np.abs(sharp.image - fine).mean(-1)
    assert err[outline].mean() < 0.7 * err_sharp[outline].mean()
    # Blended, not blurred: away from outlines it is the same picture.
    assert err[~outline].mean() < 1.0
