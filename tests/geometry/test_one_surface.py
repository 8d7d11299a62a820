"""One surface per place in the 3-D exports (`geometry/one_surface.py` through
`tours.mesh_export.scene_meshes`): on the demo world seen from three scenes with their exact
depth, each place is drawn by one scene, no sheet or fin is left, and the far field stands
on the backdrop."""

import numpy as np
import pytest

from editor.geometry import mesh, one_surface, synth
from editor.ops import worlds
from editor.tours import mesh_export
from editor.world.model import ImageRef

PLACES = ((0.0, 0.0), (0.4, 0.0), (0.0, 0.4))


@pytest.fixture(scope="module")
def world():
    first = synth.render_demo(0.0, 0.0, 256)
    w = worlds.world_from_panorama(first.image, "Three views", "", "test", "Plaza")
    w.update_scene("s1", depth=ImageRef(first.depth), depth_origin="exact")
    for k, at in enumerate(PLACES[1:]):
        view = synth.render_demo(*at, 256)
        scene = w.add_scene(worlds.root_scene(w, view.image, f"view {k}", "test",
                                              cell=(k + 1, 0)))
        w.update_scene(scene.id, position=at, depth=ImageRef(view.depth),
                       depth_origin="exact")
    return w


def placed(world, monkeypatch=None, **constants):
    """Each scene's triangles in world coordinates, with `constants` of one_surface set."""
    for name, value in constants.items():
        monkeypatch.setattr(one_surface, name, value)
    out = []
    for scene, _, surface in mesh_export.scene_meshes(world):
        at = mesh.viewpoint(scene.position, world.camera_height)
        out.append((scene.id, surface, surface.vertices[surface.faces] + at))
    return out


def floor_owners(triangles, cell=0.05, reach=1.0):
    """For each floor cell within `reach` of the origin: how many scenes draw it."""
    owners: dict = {}
    for sid, _, corners in triangles:
        centroid = corners.mean(axis=1)
        on_floor = np.all(np.abs(corners[:, :, 1]) < 0.01, axis=1)
        close = np.hypot(centroid[:, 0], centroid[:, 2]) < reach
        for key in map(tuple, np.floor(centroid[on_floor & close][:, [0, 2]] / cell).astype(int)):
            owners.setdefault(key, set()).add(sid)
    return np.array([len(v) for v in owners.values()])


def test_each_floor_place_is_drawn_by_one_scene(world, monkeypatch):
    # Before: every scene drew all it saw, so the floor round the three was drawn three times.
    everyone = floor_owners(placed(world, monkeypatch, OWNER_MARGIN=np.inf, STRETCH=np.inf,
                                   FIN_TOLERANCE=np.inf))
    assert np.mean(everyone >= 2) > 0.9
    monkeypatch.undo()
    owners = floor_owners(placed(world))
    assert len(owners) >= 0.95 * len(everyone)          # no place lost…
    assert np.mean(owners >= 2) < 0.25                  # …and most drawn once (the margin
    assert np.mean(owners >= 3) < 0.05                  # overlaps owners' borders a little)


def test_no_sheet_and_no_fin_is_left(world):
    meshes = placed(world)
    backdrop = one_surface.Backdrop.round(np.array(
        [mesh.viewpoint(s.position, world.camera_height) for s in world.scenes.values()]))
    viewers = [one_surface.Viewer.of(mesh.viewpoint(s.position, world.camera_height),
                                     mesh.Grid.sample(s.depth.get(), 128))
               for s in world.scenes.values()]
    rows = mesh.rows_for_triangles(128, mesh_export.DEFAULT_MAX_TRIANGLES // 3)
    for n, (sid, surface, corners) in enumerate(meshes):
        *_, stretch = one_surface.footprints(corners, viewers[n].at,
                                             one_surface.grid_angle(rows))
        # (the backdrop's owner's far field, pulled in onto it, is left out)
        radial = np.hypot(corners[..., 0] - backdrop.centre[0],
                          corners[..., 2] - backdrop.centre[1])
        inside = radial.max(axis=1) < 0.999 * backdrop.radius
        assert stretch[inside].max() <= one_surface.STRETCH, sid
        # A silhouette's closing patch is kept only where no other scene sees through it.
        fins = corners[surface.filled & inside].mean(axis=1)
        for k, witness in enumerate(viewers):
            if k != n and len(fins):
                r, nearest, *_ = witness.looked_up(fins)
                assert not np.any(np.isfinite(nearest) & (nearest > r * 1.06)), (sid, k)


def test_the_far_field_is_drawn_once_on_the_backdrop(world):
    meshes = placed(world)
    backdrop = one_surface.Backdrop.round(np.array(
        [mesh.viewpoint(s.position, world.camera_height) for s in world.scenes.values()]))
    assert backdrop.radius == pytest.approx(np.hypot(0.2, 0.2) + one_surface.BACKDROP_MARGIN)
    on_backdrop = []
    for sid, surface, corners in meshes:
        r = np.hypot(corners[..., 0] - backdrop.centre[0], corners[..., 2] - backdrop.centre[1])
        assert r.max() <= backdrop.radius * (1 + 1e-4), sid  # nothing beyond the backdrop
        assert corners[..., 1].min() >= -1e-4, sid            # nor below the floor
        on_backdrop.append(int(np.all(r > 0.999 * backdrop.radius, axis=1).sum()))
    assert backdrop.owner == 0   # all three as near its centre: the first
    # The demo's floor goes on to the horizon: only the owner draws it on the backdrop
    # (the others' triangles that reach past it from inside end on it).
    assert on_backdrop[0] > 100 and on_backdrop[1:] == [0, 0]


def test_a_pulled_in_point_stays_on_its_ray():
    backdrop = one_surface.Backdrop(np.array([0.0, 0.0]), 2.0, 0)
    eye = np.array([0.5, 0.3, -0.2])
    far = np.array([[10.0, 0.0, 3.0], [-7.0, 0.0, -9.0], [0.2, 0.0, 0.1]])
    pulled = backdrop.pulled_in(far, eye)
    assert np.hypot(pulled[:2, 0], pulled[:2, 2]) == pytest.approx([2.0, 2.0])
    assert np.array_equal(pulled[2], far[2])            # inside: unchanged
    for p, q in zip(pulled[:2], far[:2]):
        a, b = (p - eye) / np.linalg.norm(p - eye), (q - eye) / np.linalg.norm(q - eye)
        assert a == pytest.approx(b)
        assert 0.0 < p[1] < 0.3                          # above the floor, below the eye
