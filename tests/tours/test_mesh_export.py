"""The 3-D exports (GLB meshes, PLY points): round trips through loaders, placement in
world coordinates against the demo world's truth, the validator, safe writing."""

import json
import math
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from editor.ops import spawn, worlds
from editor.geometry import synth
from editor import tours
from editor.world.model import ImageRef
from editor.restoration.restore import Cancelled
from editor.tours import MeshOptions

HOSTILE_TITLE = '</script>"quoted" \\ and a\nnewline'
HEIGHT = 0.3
AT = (0.5, 0.25)  # s2's position, north and east of s1


@pytest.fixture(scope="module")
def world():
    """s1 at the origin and s2 at AT with their exact depth; s3 without depth."""
    first = synth.render_demo(0.0, 0.0, 256)
    w = worlds.world_from_panorama(first.image, "Mesh world", "", "test", "Plaza")
    w.update_scene("s1", depth=ImageRef(first.depth), depth_origin="exact")
    second = synth.render_demo(*AT, 256)
    s2 = w.add_scene(worlds.root_scene(w, second.image, HOSTILE_TITLE, "test", cell=(1, 0)))
    w.update_scene(s2.id, position=AT, depth=ImageRef(second.depth), depth_origin="exact")
    spawn.apply_spawn(w, spawn.spawn_scene(first.image, spawn.SpawnRequest("s1", 180.0, 0.35)))
    assert w.camera_height == HEIGHT and w.scenes["s3"].depth is None
    return w


def glb_json(path):
    data = Path(path).read_bytes()
    magic, version, _ = struct.unpack("<4sII", data[:12])
    assert magic == b"glTF" and version == 2
    length, kind = struct.unpack("<I4s", data[12:20])
    assert kind == b"JSON"
    return json.loads(data[20:20 + length])


def test_glb_round_trip_nodes_names_extras_texture(tmp_path, world):
    out = tours.export_world(world, tmp_path / "world.glb", "glb")
    assert out == tmp_path / "world.glb" and os.listdir(tmp_path) == ["world.glb"]
    tree = glb_json(out)
    assert tree["asset"]["version"] == "2.0" and tree["asset"]["generator"].startswith("Unroll")
    nodes = {n["name"]: n for n in tree["nodes"] if "mesh" in n}
    assert sorted(nodes) == sorted(["s1: Plaza", f"s2: {HOSTILE_TITLE}"])  # s3 has no depth
    extras = nodes[f"s2: {HOSTILE_TITLE}"]["extras"]
    assert extras == {"unroll_scene": "s2", "title": HOSTILE_TITLE, "position": list(AT),
                      "depth": "exact", "camera_height": HEIGHT}
    assert tree["scenes"][0]["extras"]["unroll_world"] == "Mesh world"
    assert {i["mimeType"] for i in tree["images"]} == {"image/jpeg"}
    assert all(m["extensions"] == {"KHR_materials_unlit": {}} and m["doubleSided"]
               for m in tree["materials"])

    scene = trimesh.load(out)
    assert len(scene.graph.nodes_geometry) == 2
    for name, (x, y) in (("s1: Plaza", (0.0, 0.0)), (f"s2: {HOSTILE_TITLE}", AT)):
        placement, geometry = scene.graph[name]
        assert np.allclose(placement[:3, 3], [y, HEIGHT, -x])  # east, eye height, south
        mesh = scene.geometry[geometry]
        assert 0 < len(mesh.faces) <= MeshOptions().max_triangles // 2
        texture = mesh.visual.material.baseColorTexture
        assert texture.size == (256, 128)  # the panorama, no wider than it is


def true_floor_point(x0, y0, yaw, pitch):
    """Where the ray from (x0, y0) at yaw/pitch (degrees) meets the demo floor, glTF axes."""
    t = HEIGHT / math.sin(math.radians(-pitch))
    cp = math.cos(math.radians(pitch))
    x = x0 + t * cp * math.cos(math.radians(yaw))
    y = y0 + t * cp * math.sin(math.radians(yaw))
    return np.array([y, 0.0, -x])


def test_glb_floor_lands_at_zero_where_the_demo_world_has_it(tmp_path, world):
    scene = trimesh.load(tours.export_world(world, tmp_path / "w.glb", "glb"))
    label = synth.render_demo(*AT, 256).label
    placement, _ = scene.graph[f"s2: {HOSTILE_TITLE}"]
    eye = placement[:3, 3]
    # Each place is drawn by one scene: the floor seen from s2 may be s1's to draw.
    points = np.concatenate([trimesh.transform_points(scene.geometry[g].vertices, t)
                             for t, g in (scene.graph[n] for n in scene.graph.nodes_geometry)])
    checked = 0
    for yaw, pitch in ((0, -30), (45, -40), (-120, -25), (170, -60)):
        col = int((yaw + 180) / 360 * 256)
        row = int((90 - pitch) / 180 * 128)
        if label[row, col] != 1:  # something stands on the floor there
            continue
        expected = true_floor_point(*AT, yaw, pitch)
        rays = (points - eye) / np.linalg.norm(points - eye, axis=1, keepdims=True)
        nearest = points[np.argmax(rays @ ((expected - eye) / np.linalg.norm(expected - eye)))]
        assert nearest[1] == pytest.approx(0.0, abs=1e-4)  # the floor is at Y = 0
        # …at the right place: within the grid's spacing of the true hit point.
        assert np.linalg.norm(nearest - expected) < 0.05 * np.linalg.norm(expected - eye)
        checked += 1
    assert checked >= 3
    assert min(points[:, 1]) == pytest.approx(0.0, abs=1e-4)


def test_glb_proxies_budget_and_texture_width(tmp_path, world):
    options = MeshOptions(max_triangles=30_000, proxies=True)
    out = tours.export_world(world, tmp_path / "w", "glb", max_width=128, mesh_options=options)
    assert out.name == "w.glb"  # the suffix is added
    scene = trimesh.load(out)
    assert len(scene.graph.nodes_geometry) == 3
    faces = [len(scene.geometry[scene.graph[n][1]].faces) for n in scene.graph.nodes_geometry]
    assert sum(faces) <= 30_000
    placement, geometry = scene.graph["s3: " + world.scenes["s3"].title]
    proxy = trimesh.transform_points(scene.geometry[geometry].vertices, placement)
    assert min(proxy[:, 1]) == pytest.approx(0.0, abs=1e-5)  # its floor
    assert np.linalg.norm(proxy - placement[:3, 3], axis=1).max() == pytest.approx(1, abs=1e-5)
    node = next(n for n in glb_json(out)["nodes"] if n.get("name", "").startswith("s3:"))
    assert node["extras"]["depth"] == "proxy"
    for n in scene.graph.nodes_geometry:
        assert scene.geometry[scene.graph[n][1]].visual.material.baseColorTexture.size == \
            (128, 64)


def test_ply_points_in_world_coordinates(tmp_path, world):
    out = tours.export_world(world, tmp_path / "w.ply", "ply",
                             mesh_options=MeshOptions(max_points=40_000))
    cloud = trimesh.load(out)
    assert isinstance(cloud, trimesh.PointCloud)
    assert 0 < len(cloud.vertices) <= 40_000
    assert cloud.colors.shape == (len(cloud.vertices), 4) and cloud.colors[:, :3].std() > 10
    assert cloud.vertices[:, 1].min() == pytest.approx(0.0, abs=1e-4)  # floor at Y = 0
    # Both scenes' floors: points around both viewpoints, just below each.
    for x, y in ((0.0, 0.0), AT):
        under = np.linalg.norm(cloud.vertices[:, [0, 2]] - [y, -x], axis=1) < 0.05
        assert under.any() and np.allclose(cloud.vertices[under, 1], 0.0, atol=1e-4)


def test_no_depth_anywhere_too_small_a_budget_and_zip(tmp_path, world, small_world):
    with pytest.raises(tours.ExportError, match="floor proxies instead") as nothing:
        tours.export_world(small_world, tmp_path / "w.glb", "glb")
    assert "--" not in str(nothing.value)  # no command-line flag: the editor says it too
    out = tours.export_world(small_world, tmp_path / "w.glb", "glb",
                             mesh_options=MeshOptions(proxies=True))
    assert len(trimesh.load(out).graph.nodes_geometry) == 3
    with pytest.raises(tours.ExportError, match="too few for 2 scene"):
        tours.export_world(world, tmp_path / "x.glb", "glb",
                           mesh_options=MeshOptions(max_triangles=300))
    with pytest.raises(tours.ExportError, match="one file, not a zip"):
        tours.export_world(world, tmp_path / "x.glb", "glb", as_zip=True)
    assert sorted(os.listdir(tmp_path)) == ["w.glb"]


def test_replacing_only_earlier_exports(tmp_path, world):
    out = tmp_path / "w.glb"
    out.write_bytes(b"my own notes")
    with pytest.raises(tours.ExportError, match="already exists"):
        tours.export_world(world, out, "glb", overwrite=False)
    with pytest.raises(tours.ExportError, match="not a GLB file"):
        tours.export_world(world, out, "glb")
    assert out.read_bytes() == b"my own notes"
    out.unlink()
    tours.export_world(world, out, "glb")
    first = out.stat().st_ino
    tours.export_world(world, out, "glb", mesh_options=MeshOptions(max_triangles=10_000))
    assert out.stat().st_ino != first  # replaced by a rename, not rewritten in place
    (tmp_path / "d.glb").mkdir()
    with pytest.raises(tours.ExportError, match="is a folder"):
        tours.export_world(world, tmp_path / "d.glb", "glb")
    shutil.copy(out, tmp_path / "w.ply")
    with pytest.raises(tours.ExportError, match="not a PLY file"):
        tours.export_world(world, tmp_path / "w.ply", "ply")


def test_cancelled_or_failed_export_leaves_nothing(tmp_path, world, monkeypatch):
    with pytest.raises(Cancelled):
        tours.export_world(world, tmp_path / "w.glb", "glb", cancel=lambda: True)
    calls = []
    with pytest.raises(Cancelled):
        tours.export_world(world, tmp_path / "w.ply", "ply",
                           cancel=lambda: calls.append(1) or len(calls) > 1)
    assert os.listdir(tmp_path) == []

    def full_disk(fd):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(tours.ExportError, match="No space left.*nothing was written"):
        tours.export_world(world, tmp_path / "w.glb", "glb")
    monkeypatch.undo()
    assert os.listdir(tmp_path) == []


VALIDATOR = Path(os.environ.get("UNROLL_GLTF_VALIDATOR", Path.home() / ".cache" / "unroll-test"
                                / "node_modules"))


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_khronos_validator_finds_no_error_or_warning(tmp_path, world):
    if not (VALIDATOR / "gltf-validator").is_dir():
        pytest.skip(f"gltf-validator is not installed in {VALIDATOR} (tools/test.sh installs it)")
    out = tours.export_world(world, tmp_path / "w.glb", "glb",
                             mesh_options=MeshOptions(proxies=True))
    script = Path(__file__).with_name("validate_gltf.js")
    run = subprocess.run(["node", str(script), str(out)], capture_output=True, text=True,
                         env={**os.environ, "NODE_PATH": str(VALIDATOR)}, timeout=120)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    problems = [m for m in report["messages"] if m["severity"] < 2]  # 0 errors, 1 warnings
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, problems


def test_a_failed_export_leaves_no_folder_it_made(tmp_path, small_demo_pano):
    from editor import tours
    no_depth = worlds.world_from_panorama(small_demo_pano, "Flat", "", "test")
    with pytest.raises(tours.ExportError, match="depth"):
        tours.export_world(no_depth, tmp_path / "new" / "sub" / "x.glb", "glb")
    assert not (tmp_path / "new").exists()
    (tmp_path / "kept").mkdir()
    with pytest.raises(tours.ExportError):
        tours.export_world(no_depth, tmp_path / "kept" / "sub" / "x.ply", "ply")
    assert (tmp_path / "kept").is_dir() and not (tmp_path / "kept" / "sub").exists()
