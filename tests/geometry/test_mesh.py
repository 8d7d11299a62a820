"""Scene surfaces as meshes and points (editor/mesh.py), against the demo world's truth."""

import math

import numpy as np
import pytest

from editor.geometry import mesh, synth

HEIGHT = 0.3  # synth's camera height


@pytest.fixture(scope="module")
def render():
    return synth.render_demo(0.0, 0.0, 512)


def world_axes(v):
    """glTF axes (east, up, south) back to ours (north, east, up)."""
    return np.stack([-v[:, 2], v[:, 0], v[:, 1]], axis=1)


def test_vertices_lie_on_the_true_surface_and_face_the_viewpoint(render):
    m = mesh.scene_mesh(render.depth, 200_000)
    assert 0 < len(m.faces) <= 200_000
    v = m.vertices.astype(np.float64)
    # Nothing below the floor, and the floor is there (exact depth, pixel rays).
    assert v[:, 1].min() == pytest.approx(-HEIGHT, abs=1e-5)
    assert np.mean(np.abs(v[:, 1] + HEIGHT) < 1e-5) > 0.3
    # Every front face (counter-clockwise, right-handed) turns towards the viewpoint.
    a, b, c = (v[m.faces[:, k]] for k in range(3))
    facing = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3)
    assert (facing < 0).all()


def test_texture_coordinates_point_where_each_vertex_is_seen(render):
    m = mesh.scene_mesh(render.depth, 50_000)
    x, y, z = world_axes(m.vertices.astype(np.float64)).T
    yaw = np.degrees(np.arctan2(y, x))
    pitch = np.degrees(np.arctan2(z, np.hypot(x, y)))
    u, v = m.uv[:, 0], m.uv[:, 1]
    assert np.allclose(((u * 360 - 180) - yaw + 180) % 360 - 180, 0, atol=1e-3)
    assert np.allclose(90 - v * 180, pitch, atol=1e-3)
    assert u.min() > 0 and u.max() < 1 + 1 / 256 and 0 < v.min() and v.max() < 1


def test_triangles_do_not_span_silhouettes_and_the_sky_is_left_out(render):
    m = mesh.scene_mesh(render.depth, 200_000)
    assert np.isfinite(m.vertices).all()
    # Each vertex's pixel (from its texture coordinate) says which surface it is on; a
    # triangle joining two surfaces with a depth jump would span a silhouette. The few
    # left are where the depth warp's cut test keeps them too: an object's foot against
    # the far floor at the horizon, whose grazing steps are as large as the jump.
    h, w = render.depth.shape
    x = np.floor(m.uv[:, 0] * w).astype(int) % w
    y = np.floor(m.uv[:, 1] * h).astype(int)
    label = render.label[y, x][m.faces]
    r = np.linalg.norm(m.vertices, axis=1)[m.faces]
    spanning = (label.min(1) != label.max(1)) & (r.max(1) / r.min(1) > 1.5)
    assert spanning.mean() < 1e-4
    assert (label > 0).all()  # label 0 is the sky


@pytest.mark.parametrize("budget", [mesh.MIN_TRIANGLES, 5_000, 123_457, 10**7])
def test_triangle_budget(render, budget):
    m = mesh.scene_mesh(render.depth, budget)
    assert len(m.faces) <= max(budget, mesh.MIN_TRIANGLES)
    rows = mesh.rows_for_triangles(256, budget)
    assert 4 * rows * (rows - 1) <= budget or rows == 256
    assert rows == 256 or 4 * (rows + 1) * rows > budget  # the finest that fits


def test_points_carry_their_pixels_colour(render):
    import io
    import trimesh
    from editor.ops import worlds
    from editor.tours import MeshOptions, mesh_export
    from editor.world.model import ImageRef
    world = worlds.world_from_panorama(render.image)
    world.update_scene("s1", depth=ImageRef(render.depth), depth_origin="exact")
    cloud = trimesh.load(io.BytesIO(mesh_export.ply_bytes(world, MeshOptions(max_points=20_000))),
                         file_type="ply")
    p, c = np.asarray(cloud.vertices), np.asarray(cloud.colors)[:, :3]
    assert len(p) == len(c) <= 20_000 and c.dtype == np.uint8
    assert len(np.unique(p, axis=0)) == len(p)  # each node once, the seam's too
    x, y, z = world_axes(p - mesh.viewpoint((0.0, 0.0), HEIGHT)).T
    col = np.floor((np.degrees(np.arctan2(y, x)) + 180) / 360 * 512).astype(int) % 512
    row = np.floor((90 - np.degrees(np.arctan2(z, np.hypot(x, y)))) / 180 * 256).astype(int)
    assert (render.image[row, col][:, ::-1] == c).all()  # BGR in, RGB out


def test_the_proxy_is_the_sphere_cut_by_the_floor():
    d = mesh.proxy_depth(32, HEIGHT)
    m = mesh.scene_mesh(d, 10**6)
    r = np.linalg.norm(m.vertices, axis=1)
    on_floor = np.abs(m.vertices[:, 1] + HEIGHT) < 1e-5
    assert on_floor.any() and np.allclose(r[~on_floor], 1.0, atol=1e-5)
    assert (r[on_floor] <= 1 + 1e-5).all()
    assert len(m.faces) == 4 * 32 * 31  # nothing cut: the crease is no depth jump


def test_viewpoint_and_axes():
    assert np.allclose(mesh.viewpoint((0.5, 0.25), HEIGHT), [0.25, HEIGHT, -0.5])
    north, east, up = np.eye(3)
    assert np.allclose(mesh.gltf_axes(north), [0, 0, -1])
    assert np.allclose(mesh.gltf_axes(east), [1, 0, 0])
    assert np.allclose(mesh.gltf_axes(up), [0, 1, 0])
    # Not mirrored: east × up = south in glTF's right-handed axes, as on the ground.
    assert np.allclose(np.cross(mesh.gltf_axes(east), mesh.gltf_axes(up)),
                       mesh.gltf_axes(-north))
    assert math.isclose(np.linalg.det(np.stack([mesh.gltf_axes(e) for e in np.eye(3)])), -1)


def test_cut_quads_between_surfaces_are_closed_at_the_nearer_one(render):
    """From the viewpoint nothing shows through a silhouette: every quad of four surface
    corners has its two triangles, and a fill only ever pulls corners nearer."""
    m = mesh.scene_mesh(render.depth, 200_000)
    grid = mesh.Grid.sample(render.depth, mesh.rows_for_triangles(256, 200_000))
    finite = np.isfinite(grid.depth)
    right = np.roll(finite, -1, axis=1)
    surface_quads = finite[:-1] & finite[1:] & right[:-1] & right[1:]
    # (and the cut quads' triangles along the edge, once more: mesh.kept_halves)
    halves = (mesh.kept_halves(grid.depth) > 0) & ~mesh.surface_quads(grid.depth)[0]
    assert len(m.faces) == 2 * surface_quads.sum() + halves.sum()
    h, w = render.depth.shape
    x = np.floor(m.uv[:, 0] * w).astype(int) % w
    y = np.floor(m.uv[:, 1] * h).astype(int)
    r = np.linalg.norm(m.vertices, axis=1)
    pulled = r < render.depth[y, x] * (1 - 1e-4)
    assert pulled.any() and (r <= render.depth[y, x] * (1 + 1e-5)).all()
