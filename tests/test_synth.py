"""The procedural demo world: the ray caster's culling and the demo world's antialiasing."""

import numpy as np
import pytest

from editor import synth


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
