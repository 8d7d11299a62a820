"""Importing tours: Pannellum dialects, GPano crops, and hostile input of every kind."""

import json
import io
import os
import stat
import struct
import subprocess
import sys
import tempfile
import zipfile
import zlib

import numpy as np
import pytest
from PIL import Image

from editor.world import gpano
from editor import tours
from editor.tours import bundle
from editor.tours import TourImportError


def pano_file(path, color, h=64):
    img = np.zeros((h, 2 * h, 3), np.uint8)
    img[:] = color
    img[:, : h // 4] = (255, 255, 255)  # a marker at yaw -180..-135
    Image.fromarray(img).save(path)
    return path


PAGE = """<!doctype html><html><head>
<script src="https://cdn.example/pannellum.js"></script></head><body>
<div id="panorama"></div>
<script>
// A real-world style page: comments, single quotes, trailing commas, unquoted keys.
var unused = "pannellum.viewer('nope', {broken";  /* a string that looks like a call */
pannellum.viewer('panorama', {
    "default": {
        firstScene: 'hall',   // start here
        sceneFadeDuration: 1000,
    },
    scenes: {
        hall: {
            title: 'Great hall',
            type: 'equirectangular',
            panorama: 'img/hall.png',
            hotSpots: [
                {pitch: -10, yaw: 2, type: 'scene', text: 'North door', sceneId: 'north',},
                {pitch: -10, yaw: 91, type: 'scene', text: 'East', sceneId: 'east'},
                {pitch: -5, yaw: 45, type: 'info', text: 'A painting'},
                {pitch: -10, yaw: -135, type: 'scene', text: 'Corner', sceneId: 'corner'},
            ],
        },
        north: {title: "North", type: "equirectangular", panorama: "img/north.png",
                hotSpots: [{pitch: 0, yaw: 180, type: "scene", sceneId: "hall"}]},
        east: {title: "East", type: "equirectangular", panorama: "img/east.png"},
        corner: {title: "Corner", type: "equirectangular", panorama: "img/corner.png",},
    },
});
</script></body></html>
"""


@pytest.fixture
def pannellum_page(tmp_path):
    (tmp_path / "tour" / "img").mkdir(parents=True)
    for name, color in [("hall", (200, 0, 0)), ("north", (0, 200, 0)), ("east", (0, 0, 200)),
                        ("corner", (90, 90, 90))]:
        pano_file(tmp_path / "tour" / "img" / f"{name}.png", color)
    page = tmp_path / "tour" / "index.html"
    page.write_text(PAGE)
    return page


def test_pannellum_page_with_js_dialect(pannellum_page):
    world = tours.import_tour(pannellum_page)
    assert world.start == "hall" and world.scenes["hall"].title == "Great hall"
    assert set(world.scenes) == {"hall", "north", "east", "corner"}
    assert world.scenes["hall"].cell == (0, 0)
    assert world.scenes["north"].cell == (0, -1)   # yaw 2 ≈ north
    assert world.scenes["east"].cell == (1, 0)     # yaw 91 ≈ east
    assert world.scenes["corner"].cell is None     # yaw -135: off-grid, at its yaw
    x, y = world.scenes["corner"].position
    assert np.degrees(np.arctan2(y, x)) == pytest.approx(-135, abs=1e-6)
    assert ("hall", "north") in world.links and ("north", "hall") in world.links
    assert ("hall", "east") in world.links and ("east", "hall") not in world.links
    # The panorama came from the path relative to the page, red in RGB = BGR (0, 0, 200).
    assert world.scenes["hall"].panorama.get()[32, 100].tolist() == [0, 0, 200]


def test_pannellum_variable_config_and_json_file(tmp_path, pannellum_page):
    text = PAGE.replace("pannellum.viewer('panorama', {", "var cfg = {").replace(
        "});\n</script>", "};\nvar v = pannellum.viewer(document.getElementById('p'), cfg);\n</script>")
    page2 = pannellum_page.with_name("variable.html")
    page2.write_text(text)
    assert len(tours.import_tour(page2).scenes) == 4
    conf = pannellum_page.with_name("tour.json")
    conf.write_text('{"default": {"firstScene": "north"}, "scenes": {"north": {"type": '
                    '"equirectangular", "panorama": "img/north.png", "northOffset": 90}}}')
    world = tours.import_tour(conf)
    pano = world.scenes["north"].panorama.get()
    # northOffset 90 rolls the image so north is at its centre: the marker moves right.
    assert pano[10, 40].tolist() == [255, 255, 255] and pano[10, 5].tolist() != [255, 255, 255]


@pytest.mark.parametrize("panorama,needle", [("https://example.com/a.jpg", "remote"),
                                             ("../../etc/passwd", "outside"),
                                             ("img/missing.png", "missing")])
def test_bad_panorama_paths(pannellum_page, panorama, needle):
    conf = pannellum_page.with_name("bad.json")
    conf.write_text('{"scenes": {"a": {"type": "equirectangular", "panorama": "%s"}}}' % panorama)
    with pytest.raises(TourImportError, match=needle):
        tours.import_tour(conf)


def test_nan_and_garbage_json(tmp_path):
    (tmp_path / "nan.json").write_text('{"scenes": {"a": {"yaw": NaN}}}')
    with pytest.raises(TourImportError, match="NaN"):
        tours.import_tour(tmp_path / "nan.json")
    (tmp_path / "dup.json").write_text('{"scenes": {"a": {}, "a": {}}}')
    with pytest.raises(TourImportError, match="appears twice"):
        tours.import_tour(tmp_path / "dup.json")
    (tmp_path / "junk.json").write_text("{{{ not json")
    with pytest.raises(TourImportError, match="junk.json"):
        tours.import_tour(tmp_path / "junk.json")
    (tmp_path / "page.html").write_text("<html>no viewer here</html>")
    with pytest.raises(TourImportError, match="no pannellum.viewer"):
        tours.import_tour(tmp_path / "page.html")


def test_image_bomb_in_a_tour_is_refused_before_decoding(tmp_path):
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 60000, 30000, 8, 2, 0, 0, 0)) \
        + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")
    (tmp_path / "bomb.png").write_bytes(png)
    (tmp_path / "t.json").write_text('{"scenes": {"a": {"type": "equirectangular", '
                                     '"panorama": "bomb.png"}}}')
    with pytest.raises(TourImportError, match="60000×30000"):
        tours.import_tour(tmp_path / "t.json")


def test_gpano_cropped_jpeg_is_padded(tmp_path):
    crop = np.full((50, 300, 3), 180, np.uint8)
    ok = Image.fromarray(crop)
    buf = io.BytesIO()
    ok.save(buf, "JPEG", quality=95)
    jpeg = gpano.add_to_jpeg(buf.getvalue(), 400, 200)
    # Rewrite the packet as a cropped area 300×50 at (50, 60) of a 400×200 panorama.
    jpeg = jpeg.replace(b'CroppedAreaImageWidthPixels="400"', b'CroppedAreaImageWidthPixels="300"') \
        .replace(b'CroppedAreaImageHeightPixels="200"', b'CroppedAreaImageHeightPixels="50"') \
        .replace(b'CroppedAreaLeftPixels="0"', b'CroppedAreaLeftPixels="50"') \
        .replace(b'CroppedAreaTopPixels="0"', b'CroppedAreaTopPixels="60"')
    (tmp_path / "crop.jpg").write_bytes(jpeg)
    world = tours.import_tour(tmp_path / "crop.jpg")
    pano = world.scenes["s1"].panorama.get()
    assert pano.shape == (200, 400, 3)
    assert pano[80, 200].mean() > 150 and pano[10, 200].mean() == 0 and pano[80, 20].mean() == 0


def make_zip(path, members, symlink=None):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members:
            z.writestr(name, data)
        if symlink:
            info = zipfile.ZipInfo(symlink)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            z.writestr(info, "/etc/passwd")
    return path


@pytest.mark.parametrize("members,symlink,needle", [
    ([("/abs/index.html", "x")], None, "absolute"),
    ([("../evil.txt", "x")], None, "'..'"),
    ([("C:/windows/evil.txt", "x")], None, "drive letter"),
    ([("a\\..\\evil.txt", "x")], None, "backslash"),
    ([("index.html", "x")], "link", "symlink"),
    ([("a.txt", "1"), ("A.txt", "2")], None, "twice"),
    ([("zeros.bin", b"\0" * (20 * 2**20))], None, "zip bomb"),
])
def test_hostile_zips_are_refused(tmp_path, members, symlink, needle):
    bad = make_zip(tmp_path / "bad.zip", members, symlink)
    before = set(os.listdir(tempfile.gettempdir()))
    with pytest.raises(TourImportError, match=needle):
        tours.import_tour(bad)
    leftovers = {p for p in set(os.listdir(tempfile.gettempdir())) - before
                 if p.startswith("unroll-import-")}
    assert not leftovers
    assert not (tmp_path / "evil.txt").exists()


def test_zip_caps_on_entries_and_sizes(tmp_path, monkeypatch):
    many = make_zip(tmp_path / "many.zip", [(f"f{i}.txt", "x") for i in range(30)])
    monkeypatch.setattr(bundle, "MAX_ENTRIES", 10)
    with pytest.raises(TourImportError, match="entries"):
        tours.import_tour(many)
    monkeypatch.setattr(bundle, "MAX_ENTRIES", 20_000)
    big = make_zip(tmp_path / "big.zip", [("big.bin", os.urandom(4096))])
    monkeypatch.setattr(bundle, "MAX_ENTRY_BYTES", 1000)
    with pytest.raises(TourImportError, match="above the limit"):
        tours.import_tour(big)
    monkeypatch.setattr(bundle, "MAX_ENTRY_BYTES", 2**30)
    monkeypatch.setattr(bundle, "MAX_TOTAL_BYTES", 3000)
    two = make_zip(tmp_path / "two.zip", [("a.bin", os.urandom(2000)), ("b.bin", os.urandom(2000))])
    with pytest.raises(TourImportError, match="uncompressed"):
        tours.import_tour(two)
    (tmp_path / "broken.zip").write_bytes(b"PK\x03\x04 this is not a zip")
    with pytest.raises(TourImportError, match="not a readable zip"):
        tours.import_tour(tmp_path / "broken.zip")


def test_zip_without_a_tour(tmp_path):
    z = make_zip(tmp_path / "empty.zip", [("readme.txt", "hello")])
    with pytest.raises(TourImportError, match="no tour found"):
        tours.import_tour(z)


def test_cli_import_failure_leaves_the_world_untouched(tmp_path, pannellum_page):
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

    def run(*args):
        return subprocess.run([sys.executable, "-m", "editor", *map(str, args)],
                              capture_output=True, text=True, env=env, timeout=120)
    world = tmp_path / "w.world"
    r = run("import", pannellum_page, world)
    assert r.returncode == 0, r.stderr
    before = world.read_bytes()
    bad = make_zip(tmp_path / "bad.zip", [("../evil", "x")])
    r = run("import", bad, world, "--force")
    assert r.returncode == 1 and "'..'" in r.stderr and "Traceback" not in r.stderr
    assert world.read_bytes() == before
    r = run("export", world, tmp_path / "out", "--format", "web")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out" / "index.html").is_file()


def test_an_imported_tour_keeps_its_own_title_and_description(tmp_path, small_demo_pano):
    import zipfile

    import cv2
    cv2.imwrite(str(tmp_path / "p.jpg"), small_demo_pano)
    scene = {"type": "equirectangular", "panorama": "p.jpg"}
    page = ('<html><head><title>Old Mill &amp; Pond</title><meta name="description" '
            'content="a mill by a pond at dusk"></head><body><script>pannellum.viewer("p", '
            + json.dumps({"scenes": {"a": scene}}) + ");</script></body></html>")
    (tmp_path / "index.html").write_text(page)
    world = tours.import_tour(tmp_path / "index.html")
    assert world.title == "Old Mill & Pond" and world.prompt == "a mill by a pond at dusk"
    config = {"default": {"title": "From the config"}, "scenes": {"a": scene}}
    (tmp_path / "tour.json").write_text(json.dumps(config))
    assert tours.import_tour(tmp_path / "tour.json").title == "From the config"
    archive = tmp_path / "holiday.zip"  # no title anywhere: the zip's name, never a temp dir
    with zipfile.ZipFile(archive, "w") as zf:
        zf.write(tmp_path / "p.jpg", "p.jpg")
        zf.writestr("tour.json", json.dumps({"scenes": {"a": scene}}))
    assert tours.import_tour(archive).title == "holiday"
