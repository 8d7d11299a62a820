"""Hostile ids and titles in real browsers: no script from the data, no broken lookups."""

import functools
import http.server
import threading

import pytest

from editor.ops import spawn, worlds
from editor import tours
from tests.browser.test_browser import CHROMIUM, Page

playwright = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium")
XSS = '<img src=x onerror="window.__xss = 1; alert(1)">'
QUOTE_ID = 'a"] b'


@pytest.fixture(scope="module")
def hostile_world():
    from editor.geometry import synth
    pano = synth.render_demo(0.0, 0.0, 256).image
    world = worlds.world_from_panorama(pano, XSS, XSS, "test")
    world.update_scene("s1", title=XSS)
    for sid, yaw in ((QUOTE_ID, 0.0), ("__proto__", 90.0)):
        result = spawn.spawn_scene(pano, spawn.SpawnRequest("s1", yaw, 0.35, title=XSS))
        scene = spawn.make_spawned_scene(world, result, scene_id=sid)
        world.add_scene(scene)
        world.connect("s1", sid)
    return world


def test_web_tour_walks_to_scenes_with_hostile_ids(browser, hostile_world, tmp_path):
    out = tours.export_world(hostile_world, tmp_path / "tour", "web")
    page = Page(browser, (out / "index.html").as_uri())
    try:
        for sid in (QUOTE_ID, "__proto__"):
            # The scene list finds its buttons by data attribute; clicking one shows the scene.
            buttons = page.page.locator("#unroll-list button")
            [button] = [buttons.nth(i) for i in range(buttons.count())
                        if buttons.nth(i).get_attribute("data-scene") == sid]
            button.click()
            page.page.wait_for_function("id => document.body.dataset.scene === id", arg=sid,
                                        timeout=5000)
            page.page.evaluate("location.hash = '#scene=s1'")  # a deep link back
            page.page.wait_for_function("document.body.dataset.scene === 's1'", timeout=5000)
        page.page.evaluate("id => location.hash = '#scene=' + encodeURIComponent(id)", QUOTE_ID)
        page.page.wait_for_function("id => document.body.dataset.scene === id", arg=QUOTE_ID,
                                    timeout=5000)
        assert page.page.locator("#unroll-scene-title").text_content() == XSS
        assert page.page.locator("#unroll-world-title").text_content() == XSS
        assert not page.dialogs and not page.page.evaluate("window.__xss")
        assert not page.errors, page.errors
    finally:
        page.close()


@pytest.fixture
def served(tmp_path):
    """A localhost web server over tmp_path (Pannellum loads its textures over HTTP)."""
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def test_pannellum_tour_runs_no_script_from_titles(browser, hostile_world, tmp_path, served):
    tours.export_world(hostile_world, tmp_path / "tour", "pannellum")
    page = Page(browser, f"{served}/tour/index.html")
    try:
        page.page.wait_for_function(
            "(document.querySelector('.pnlm-title-box') || {}).textContent", timeout=10000)
        page.page.wait_for_function(
            "document.querySelectorAll('.pnlm-hotspot-base').length >= 2", timeout=10000)
        assert page.page.locator(".pnlm-title-box").text_content() == XSS  # shown as text
        assert not page.page.locator(".pnlm-container img[src=x]").count()
        assert not page.dialogs and not page.page.evaluate("window.__xss")
    finally:
        page.close()


def test_a_malformed_deep_link_opens_the_start_scene(browser, hostile_world, tmp_path):
    out = tours.export_world(hostile_world, tmp_path / "tour", "web")
    page = Page(browser, (out / "index.html").as_uri() + "#scene=%E0%A4%A")
    try:
        page.page.wait_for_function("document.body.dataset.scene === 's1'", timeout=5000)
        page.page.evaluate("""() => new Promise(done => {  // handled by the viewer, ours after
            addEventListener("hashchange", () => setTimeout(done), {once: true});
            location.hash = '#scene=%'; })""")
        page.settle()
        assert page.page.evaluate("document.body.dataset.scene") == "s1"
        assert not page.errors, page.errors
    finally:
        page.close()
