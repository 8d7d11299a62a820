"""Exporting world bundles, and importing them back."""

import base64
import io
import json
import math
import os
import re

import numpy as np
import pytest
from PIL import Image

from editor.world import gpano
from editor.ops import spawn, worlds
from editor import tours
from editor.base.paths import resource
from editor.tours import unroll_web
from editor.restoration.restore import Cancelled

HOSTILE_TITLE = '</script><script>alert("x")</script> & <b>bold</b>'


@pytest.fixture
def tour_world(small_demo_pano):
    world = worlds.world_from_panorama(small_demo_pano, "Tour <world>", "a plaza", "test")
    for yaw in (0.0, 90.0, 180.0):
        spawn.apply_spawn(world, spawn.spawn_scene(small_demo_pano,
                                                   spawn.SpawnRequest("s1", yaw, 0.35)))
    world.update_scene("s2", title=HOSTILE_TITLE)
    return world


def web_world_json(folder):
    page = (folder / "index.html").read_text()
    m = re.search(r'<script id="unroll-world" type="application/json">(.*?)</script>', page, re.S)
    return page, json.loads(m.group(1))


def test_web_bundle_layout_and_escaping(tmp_path, tour_world):
    out = tours.export_world(tour_world, tmp_path / "tour", "web")
    page, data = web_world_json(out)
    assert data["start"] == "s1" and [s["id"] for s in data["scenes"]][0] == "s1"
    assert data["scenes"][1]["title"] == HOSTILE_TITLE  # kept exactly, as data
    assert "<script>alert" not in page and "</b>" not in page
    assert "<title>Tour &lt;world&gt;</title>" in page
    for name in ("unroll-viewer.js", "unroll-viewer.css"):
        assert (out / name).is_file()
    level = data["scenes"][0]["levels"][0]
    script = (out / level["file"]).read_text()
    jpeg = base64.b64decode(re.search(r"base64,([^\"]+)", script).group(1))
    info = gpano.read(jpeg)
    assert info.full_width == 256 and info.cropped_width == 256 and info.heading == 0.0
    with Image.open(io.BytesIO(jpeg)) as im:  # an independent reader sees the XMP too
        assert b"GPano:ProjectionType=\"equirectangular\"" in im.info["xmp"]
    assert sorted(os.listdir(tmp_path)) == ["tour"]


def test_web_bundle_gives_the_viewer_what_it_must_agree_on(tmp_path, tour_world):
    """The camera height and the depth coding reach the viewer in the world data, so its
    scripts copy no number of Python's (no `|| 0.3` beside it)."""
    from editor.world.depth import INFINITY_CODE, LOG_MAX, LOG_MIN
    from editor.tours.web_depth import FILLED, HALF, KEPT
    tour_world.set_camera_height(0.25)
    out = tours.export_world(tour_world, tmp_path / "tour", "web")
    _, data = web_world_json(out)
    assert data["camera_height"] == 0.25
    assert data["depth_encoding"] == {"log_min": LOG_MIN, "log_max": LOG_MAX,
                                      "infinity": INFINITY_CODE, "kept": KEPT, "filled": FILLED,
                                      "half": HALF}
    viewer = "".join((out / name).read_text() for name in unroll_web.VIEWER_SCRIPTS)
    assert "|| 0." not in viewer


def test_web_bundle_loads_the_viewer_scripts_in_order(tmp_path, tour_world):
    """Plain scripts, each adding itself to window.Unroll (module scripts are refused from
    file://), named by index.html in the order they need each other."""
    out = tours.export_world(tour_world, tmp_path / "tour", "web")
    page, _ = web_world_json(out)
    assert re.findall(r'<script src="([^"]+)"></script>', page) == \
        list(unroll_web.VIEWER_SCRIPTS)
    assert unroll_web.VIEWER_SCRIPTS[0] == "unroll-geometry.js"
    assert unroll_web.VIEWER_SCRIPTS[-1] == "unroll-viewer.js"  # starts the page's viewer
    for name in unroll_web.VIEWER_FILES:
        assert (out / name).read_bytes() == resource(f"web/{name}").read_bytes()


def test_zip_bundle_and_round_trip(tmp_path, tour_world):
    out = tours.export_world(tour_world, tmp_path / "tour", "web", as_zip=True)
    assert out.name == "tour.zip" and out.is_file()
    world = tours.import_tour(out)
    assert list(world.scenes) == list(tour_world.scenes)
    assert world.start == "s1" and world.scenes["s2"].title == HOSTILE_TITLE
    assert set(world.links) == set(tour_world.links)
    for key, link in tour_world.links.items():
        assert world.links[key].yaw == pytest.approx(link.yaw)
        assert world.links[key].distance == pytest.approx(link.distance)
    for sid, s in tour_world.scenes.items():
        assert world.scenes[sid].cell == s.cell
        diff = np.abs(world.scenes[sid].panorama.get().astype(int) - s.panorama.get())
        assert diff.mean() < 4  # JPEG


@pytest.mark.parametrize("fmt", ["pannellum", "marzipano"])
def test_other_formats_round_trip(tmp_path, tour_world, fmt):
    out = tours.export_world(tour_world, tmp_path / fmt, fmt)
    world = tours.import_tour(out)
    assert sorted(world.scenes) == sorted(tour_world.scenes)
    assert world.scenes["s2"].title == HOSTILE_TITLE
    assert set(world.links) == set(tour_world.links)
    for key, link in tour_world.links.items():
        assert (world.links[key].yaw - link.yaw + 180) % 360 - 180 == pytest.approx(0, abs=1e-3)
    assert {sid: s.cell for sid, s in world.scenes.items()} == \
        {sid: s.cell for sid, s in tour_world.scenes.items()}
    with Image.open(out / "images" / "s1.jpg") as im:
        assert b"GPano" in im.info["xmp"]


def test_pannellum_config_fields(tmp_path, tour_world):
    out = tours.export_world(tour_world, tmp_path / "p", "pannellum")
    tour = json.loads((out / "tour.json").read_text())
    assert tour["default"]["firstScene"] == "s1"
    s1 = tour["scenes"]["s1"]
    assert s1["type"] == "equirectangular" and s1["panorama"] == "images/s1.jpg"
    spot = next(h for h in s1["hotSpots"] if h["sceneId"] == "s3")
    assert spot["type"] == "scene" and spot["yaw"] == pytest.approx(90.0)
    assert spot["pitch"] < 0 and spot["targetYaw"] == pytest.approx(90.0)
    assert set(spot) >= {"pitch", "yaw", "type", "text", "sceneId", "targetYaw", "targetPitch"}
    assert (out / "pannellum" / "pannellum.js").is_file()
    assert "pannellum.viewer" in (out / "index.html").read_text()


def test_marzipano_data_fields(tmp_path, tour_world):
    out = tours.export_world(tour_world, tmp_path / "m", "marzipano")
    text = (out / "data.js").read_text()
    data = json.loads(text[text.index("{"):text.rindex("}") + 1])
    s1 = data["scenes"][0]
    assert s1["id"] == "s1" and s1["name"] == "Start"
    assert set(s1["initialViewParameters"]) == {"yaw", "pitch", "fov"}
    assert s1["faceSize"] == 512 and s1["levels"][0]["fallbackOnly"]
    assert (out / "tiles" / "s1" / "1" / "f" / "0" / "0.jpg").is_file()
    assert (out / "tiles" / "s1" / "preview.jpg").is_file()
    h = next(h for h in s1["linkHotspots"] if h["target"] == "s3")
    assert h["yaw"] == pytest.approx(math.pi / 2) and h["pitch"] > 0  # Marzipano: + is down
    assert set(h) == {"yaw", "pitch", "rotation", "target"}


def test_cancelled_export_leaves_nothing(tmp_path, tour_world):
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 2

    with pytest.raises(Cancelled):
        tours.export_world(tour_world, tmp_path / "t", "web", cancel=cancel)
    with pytest.raises(Cancelled):
        calls.clear()
        tours.export_world(tour_world, tmp_path / "t", "web", as_zip=True, cancel=cancel)
    assert os.listdir(tmp_path) == []


def test_existing_target_and_bad_format(tmp_path, tour_world):
    (tmp_path / "t").mkdir()
    with pytest.raises(tours.ExportError, match="already exists"):
        tours.export_world(tour_world, tmp_path / "t", "web", overwrite=False)
    with pytest.raises(tours.ExportError, match="unknown export format"):
        tours.export_world(tour_world, tmp_path / "x", "flash")


def test_max_width_and_levels(tmp_path, tour_world):
    out = tours.export_world(tour_world, tmp_path / "t", "web", max_width=128)
    _, data = web_world_json(out)
    assert data["scenes"][0]["levels"][0]["width"] == 128
    assert unroll_web.levels_for(8192) == [8192, 4096, 2048]
    assert unroll_web.levels_for(2048) == [2048]


def test_web_bundle_ships_depth_and_reads_it_back(tmp_path, tour_world):
    """A scene with depth ships its surface grid (16-bit log depth and the editor's cut per
    quad, in one PNG); scenes without depth ship none; the import gets the depth back at
    the tour's resolution."""
    from editor.geometry import synth
    from editor.geometry.mesh import Grid, kept_halves, surface_quads
    from editor.world.model import ImageRef
    from editor.tours import web_depth
    depth = synth.render_demo(0.0, 0.0, 256).depth
    tour_world.update_scene("s1", depth=ImageRef(depth), depth_origin="exact")
    out = tours.export_world(tour_world, tmp_path / "tour", "web")
    _, data = web_world_json(out)
    entry = data["scenes"][0]["depth"]
    assert entry == {"width": 256, "file": "scenes/s1-depth.js", "origin": "exact"}
    assert all(s["depth"] is None for s in data["scenes"][1:])
    script = (out / entry["file"]).read_text()
    assert script.startswith('UnrollViewer.depth("s1", "data:image/png;base64,')
    png = base64.b64decode(re.search(r"base64,([^\"]+)", script).group(1))
    with Image.open(io.BytesIO(png)) as im:
        assert im.mode == "RGB" and im.size == (256, 128)
        rgb = np.asarray(im)
    grid = Grid.sample(depth, 128).depth
    decoded = web_depth.decode(png)
    finite = np.isfinite(grid)
    assert (np.isfinite(decoded) == finite).all()
    assert np.abs(decoded[finite] / grid[finite] - 1).max() < 3e-4  # 16-bit log2 steps
    # A hostile bundle's oversized grid is refused from its header, before decoding.
    huge = png[:16] + (60000).to_bytes(4, "big") + (30000).to_bytes(4, "big") + png[24:]
    assert web_depth.decode(huge) is None and web_depth.decode(b"GIF89a" + png) is None
    keep, fill = surface_quads(grid)
    assert ((rgb[:-1, :, 2] == web_depth.KEPT) == keep).all()
    halves = np.where(keep, 0, kept_halves(grid))
    assert ((rgb[:-1, :, 2] == web_depth.FILLED + web_depth.HALF * halves) == fill).all()
    assert (rgb[:-1, :, 2][~keep & ~fill] == web_depth.HALF * halves[~keep & ~fill]).all()
    assert fill.any() and keep.mean() > 0.3
    world = tours.import_tour(out)
    back = world.scenes["s1"].depth.get()
    assert back.shape == (128, 256) and world.scenes["s1"].depth_origin == "exact"
    both = np.isfinite(back) & np.isfinite(depth)
    assert np.median(np.abs(back[both] / depth[both] - 1)) < 0.01
    assert world.scenes["s2"].depth is None


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s.replace("base64,", "base64,A", 1), "not valid base64"),
    (lambda s: s.replace('UnrollViewer.depth("s1"', 'UnrollViewer.depth("zzz"', 1),
     "is not the depth of scene 's1'")])
def test_a_web_bundle_with_a_broken_depth_script_is_refused_in_one_line(tmp_path, tour_world,
                                                                        edit, needle):
    """Found by an adversarial run: bad base64 was an internal error; a depth script for
    another scene imported fine and then left the viewer waiting forever."""
    from editor.geometry import synth
    from editor.world.model import ImageRef
    tour_world.update_scene("s1", depth=ImageRef(synth.render_demo(0.0, 0.0, 256).depth),
                            depth_origin="exact")
    out = tours.export_world(tour_world, tmp_path / "tour", "web")
    script = out / "scenes" / "s1-depth.js"
    script.write_text(edit(script.read_text()))
    with pytest.raises(tours.TourImportError, match=needle):
        tours.import_tour(out)
    (out / "scenes" / "s1-depth.js").unlink()
    with pytest.raises(tours.TourImportError, match="the depth file 'scenes/s1-depth.js' is"):
        tours.import_tour(out)
