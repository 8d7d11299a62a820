"""Structure-aware fuzzing of tour imports: start from valid tours of each format and mutate
their fields (delete, retype, non-finite, huge, nested, path-like and HTML-like values).

The promise: an import either gives a world that saves and opens again, or raises the
documented TourImportError — never another exception, never a hang.
"""

import copy
import json
import re
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from editor.world import document
from editor.ops import spawn, worlds
from editor import tours
from editor.tours.bundle import json_for_html

HOSTILE_TEXT = ["", "nan", "inf", "a\x00b.jpg", "x" * 300 + ".jpg", "-1e999", "1e999", "../../x", "/etc/passwd", "C:\\x",
                "<img src=x onerror=alert(1)>", "a" * 300, "a\x00b", "\u202e", "__proto__",
                "https://example.com/p.jpg", "images/../../../x.jpg"]
VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70),
    st.floats(allow_nan=False, allow_infinity=False), st.sampled_from(HOSTILE_TEXT),
    st.lists(st.integers(-3, 3), max_size=3), st.dictionaries(st.text(max_size=3),
                                                              st.integers(), max_size=2),
    st.recursive(st.integers(), lambda inner: st.lists(inner, max_size=2), max_leaves=40))


def paths_in(data, prefix=()):
    """Every key path of a JSON tree (dict keys and list indices)."""
    out = [prefix]
    if isinstance(data, dict):
        for k, v in data.items():
            out += paths_in(v, prefix + (k,))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += paths_in(v, prefix + (i,))
    return out


def mutate(data, draw):
    data = copy.deepcopy(data)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in paths_in(data) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        if draw(st.booleans()) and isinstance(parent, dict):
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(VALUES)
    return data


@pytest.fixture(scope="module")
def sources(tmp_path_factory, small_demo_pano):
    """A valid two-scene tour of each format, and the JSON each one carries."""
    import cv2
    pano = cv2.resize(small_demo_pano, (64, 32), interpolation=cv2.INTER_AREA)
    world = worlds.world_from_panorama(pano, "Fuzz", "a plaza", "test")
    spawn.apply_spawn(world, spawn.spawn_scene(pano, spawn.SpawnRequest("s1", 90.0, 0.3)))
    root = tmp_path_factory.mktemp("fuzz")
    out = {}
    for fmt in tours.FORMATS:
        folder = tours.export_world(world, root / fmt, fmt)
        if fmt == "pannellum":
            (folder / "index.html").unlink()  # import from tour.json
            data = json.loads((folder / "tour.json").read_text())
        elif fmt == "web":
            page = (folder / "index.html").read_text()
            data = json.loads(re.search(r'type="application/json">(.*?)</script>', page,
                                        re.S).group(1))
        else:
            data = json.loads((folder / "data.js").read_text()[len("var APP_DATA = "):-2])
        out[fmt] = (folder, data)
    return out


def write_tour(fmt, folder, data, target):
    shutil.copytree(folder, target)
    text = json.dumps(data)
    if fmt == "pannellum":
        (target / "tour.json").write_text(text)
    elif fmt == "web":
        page = (folder / "index.html").read_text()
        page = re.sub(r'(type="application/json">)(.*?)(</script>)',
                      lambda m: m.group(1) + json_for_html(data) + m.group(3), page, flags=re.S)
        (target / "index.html").write_text(page)
    else:
        (target / "data.js").write_text(f"var APP_DATA = {text};\n")


def check_import(fmt, sources, tmp_path_factory, draw):
    folder, data = sources[fmt]
    target = tmp_path_factory.mktemp(f"m-{fmt}") / "tour"
    write_tour(fmt, folder, mutate(data, draw), target)
    try:
        world = tours.import_tour(target)
    except tours.TourImportError as exc:
        assert "\n" not in str(exc).strip()
        return
    path = target.parent / "w.world"
    document.save_world(world, path).close()
    again, doc = document.open_world(path)  # an import never writes a world that won't open
    doc.close()
    assert set(again.scenes) == set(world.scenes)


# The same cases on every machine (conftest's "repeatable" profile); HYPOTHESIS_PROFILE=explore
# draws afresh.
FUZZ = settings(max_examples=120, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@FUZZ
@given(st.data())
def test_mutated_pannellum_tours(sources, tmp_path_factory, data):
    check_import("pannellum", sources, tmp_path_factory, data.draw)


@FUZZ
@given(st.data())
def test_mutated_web_bundles(sources, tmp_path_factory, data):
    check_import("web", sources, tmp_path_factory, data.draw)


@settings(FUZZ, max_examples=60)
@given(st.data())
def test_mutated_marzipano_tours(sources, tmp_path_factory, data):
    check_import("marzipano", sources, tmp_path_factory, data.draw)
