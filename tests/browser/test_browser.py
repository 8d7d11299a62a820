"""The exported web tour in a real browser: headless Chromium, opened from file://."""

import json
import os
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from editor.ops import spawn, worlds
from editor import tours
from editor.geometry.perspective import perspective_view

playwright = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium "
                                "(tools/test.sh installs it)")
ARGS = ["--no-sandbox", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--use-gl=angle",
        "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
TITLE = '<img src=x onerror="alert(1)">North'


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    from editor.geometry import synth
    pano = synth.render_demo(0.0, 0.0, 512).image
    world = worlds.world_from_panorama(pano, "Browser world", "a plaza", "test")
    for yaw in (0.0, 90.0):
        spawn.apply_spawn(world, spawn.spawn_scene(pano, spawn.SpawnRequest("s1", yaw, 0.35)))
    world.update_scene("s2", title=TITLE)
    out = tours.export_world(world, tmp_path_factory.mktemp("web") / "tour", "web")
    return world, out


class Page:
    def __init__(self, browser, url, init_script=None):
        """`init_script` runs before the page's own (a fake navigator.xr, no WebGL…)."""
        self.context = browser.new_context(viewport={"width": 800, "height": 500})
        if init_script:
            self.context.add_init_script(init_script)
        self.page = self.context.new_page()
        self.errors, self.requests, self.dialogs = [], [], []
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.on("dialog", lambda d: (self.dialogs.append(d.message), d.dismiss()))
        self.page.goto(url)
        self.page.wait_for_function("document.readyState === 'complete'")
        if self.page.evaluate("!!window.UnrollViewer"):  # our viewer (not Pannellum's…)
            self.settle()

    def settle(self, timeout=20000):
        """Until the viewer has nothing under way: no script or image loading, no frame
        asked for (the last change is on screen), no walk."""
        self.page.wait_for_function("UnrollViewer.state().settled", timeout=timeout)

    def next_frames(self, n=2):
        """Until the page has drawn `n` more frames (what a frame's callbacks would do is
        done)."""
        self.page.evaluate("n => new Promise(done => { const tick = k => k ? "
                           "requestAnimationFrame(() => tick(k - 1)) : done(); tick(n); })", n)

    def screenshot(self):
        import cv2
        png = self.page.screenshot()
        return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)

    def close(self):
        self.page.close()
        self.context.close()


def test_panorama_draws_from_file_url_without_network(browser, bundle):
    world, out = bundle
    page = Page(browser, (out / "index.html").as_uri())
    try:
        assert page.page.evaluate("document.body.dataset.scene") == "s1"
        assert page.page.evaluate("UnrollViewer.state().pitch") == -15  # a little down…
        for sid in ("s2", "s3"):  # …so that the floor's hotspots ahead are on screen
            box = page.page.locator(f'button.unroll-hotspot[data-scene="{sid}"]').bounding_box()
            assert sid == "s3" or (box and 0 < box["x"] < 800 and 0 < box["y"] < 500)
        page.page.evaluate("UnrollViewer.setView(30, 0, 90)")
        page.settle()
        shot = page.screenshot()
        assert shot.std() > 10  # not blank
        # The colours match the scene: compare the middle with our own renderer's view.
        expected = perspective_view(world.scenes["s1"].panorama.get(), 30.0, 0.0, 90.0, 800, 500)
        band = (slice(200, 300), slice(450, 650))  # clear of the panel and the minimap
        assert np.abs(shot[band].mean(axis=(0, 1)) - expected[band].mean(axis=(0, 1))).max() < 12
        assert page.page.title() == "\u2068Start\u2069 — \u2068Browser world\u2069"
        assert not page.errors, page.errors
        assert all(u.startswith(("file://", "data:")) for u in page.requests), page.requests
    finally:
        page.close()


def test_hotspot_walks_to_the_neighbour(browser, bundle):
    world, out = bundle
    page = Page(browser, (out / "index.html").as_uri())
    try:
        page.page.evaluate("UnrollViewer.setView(0, -25, 90)")
        button = page.page.locator('button.unroll-hotspot[data-scene="s2"]')
        assert button.get_attribute("aria-label") == f"Go to \u2068{TITLE}\u2069"
        button.focus()
        page.page.keyboard.press("Enter")  # focusable and keyboard-operable
        page.page.wait_for_function("document.body.dataset.walking === 'true'", timeout=3000)
        page.page.wait_for_function("document.body.dataset.scene === 's2'", timeout=5000)
        assert page.page.locator("#unroll-scene-title").text_content() == TITLE
        assert "#scene=s2" in page.page.url
        assert not page.dialogs  # the hostile title never ran as script
        assert not page.errors, page.errors
    finally:
        page.close()


def test_deep_link_opens_the_scene_and_keys_turn(browser, bundle):
    world, out = bundle
    page = Page(browser, (out / "index.html").as_uri() + "#scene=s3")
    try:
        assert page.page.evaluate("document.body.dataset.scene") == "s3"
        yaw = page.page.evaluate("UnrollViewer.state().yaw")
        page.page.locator("#unroll-canvas").focus()
        page.page.keyboard.press("ArrowRight")
        assert page.page.evaluate("UnrollViewer.state().yaw") > yaw
        items = page.page.locator("#unroll-list button")
        assert items.first.text_content() == "Start"  # the start scene first
        assert not page.errors, page.errors
    finally:
        page.close()



def test_choosing_a_scene_during_a_walk_is_not_overridden(browser, bundle):
    """Any navigation gives up a walk under way: the walk's end does not show its target
    over the scene chosen since (from the list, then by a deep link)."""
    world, out = bundle
    page = Page(browser, (out / "index.html").as_uri())
    try:
        for choose in ("document.querySelector('#unroll-list button[data-scene=\"s3\"]').click()",
                       "location.hash = '#scene=s3'"):
            page.page.evaluate("location.hash = '#scene=s1'")
            page.page.wait_for_function("document.body.dataset.scene === 's1' && "
                                        "document.body.dataset.ready === '1'", timeout=5000)
            page.page.evaluate("UnrollViewer.walkDuration = 1500; UnrollViewer.setView(0, -25, 90)")
            page.page.locator('button.unroll-hotspot[data-scene="s2"]').click()
            started = page.page.wait_for_function(  # when the walk began, by the page's clock
                "document.body.dataset.walking === 'true' && performance.now()",
                timeout=3000).json_value()
            page.page.evaluate(choose)
            page.page.wait_for_function("document.body.dataset.scene === 's3'", timeout=5000)
            # Past the walk's end, and the frames that would have ended it.
            page.page.wait_for_function(f"performance.now() > {started} + "
                                        "UnrollViewer.walkDuration", timeout=5000)
            page.next_frames()
            state = page.page.evaluate("UnrollViewer.state()")
            assert state["scene"] == "s3" and not state["walking"], state
            assert page.page.evaluate("document.body.dataset.ready") == "1"
            assert "#scene=s3" in page.page.url
        assert not page.errors, page.errors
    finally:
        page.close()


# Counts the panoramas handed to the viewer (each one is decoded once it is).
COUNT_IMAGES = """
(() => {
  let viewer;
  window.__images = [];
  Object.defineProperty(window, "UnrollViewer", {configurable: true,
    get: () => viewer,
    set: (v) => { const image = v.image;
                  v.image = function (id) { __images.push(id); return image.apply(this, arguments); };
                  viewer = v; }});
})();
"""


def test_the_start_panorama_loads_once(browser, bundle):
    world, out = bundle
    assert "<script src=\"scenes/" not in (out / "index.html").read_text()  # the viewer loads them
    page = Page(browser, (out / "index.html").as_uri(), COUNT_IMAGES)
    try:
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=5000)
        page.page.wait_for_function("UnrollViewer.state().loading === 0")  # the neighbours too
        srcs = page.page.evaluate("[...document.scripts].map(s => s.getAttribute('src'))")
        scene_scripts = [s for s in srcs if s and s.startswith("scenes/")]
        assert scene_scripts.count("scenes/s1-512.js") == 1, srcs
        assert len(scene_scripts) == len(set(scene_scripts)), srcs
        images = page.page.evaluate("__images")
        assert images.count("s1") == 1 and sorted(images) == ["s1", "s2", "s3"], images
        assert not page.errors, page.errors
    finally:
        page.close()


RLO = "\u202eEvil"  # a right-to-left override in a title


def test_titles_are_bidi_isolated_where_composed(browser, small_demo_pano, tmp_path):
    world = worlds.world_from_panorama(small_demo_pano, RLO, "", "test")
    spawn.apply_spawn(world, spawn.spawn_scene(small_demo_pano,
                                               spawn.SpawnRequest("s1", 0.0, 0.35)))
    world.update_scene("s2", title=RLO)
    out = tours.export_world(world, tmp_path / "tour", "web")
    (out / "scenes" / "s2-256.js").unlink()
    page = Page(browser, (out / "index.html").as_uri())
    try:
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=5000)
        assert page.page.title() == "\u2068Start\u2069 — \u2068" + RLO + "\u2069"
        button = page.page.locator('button.unroll-hotspot[data-scene="s2"]')
        assert button.get_attribute("aria-label") == "Go to \u2068" + RLO + "\u2069"
        page.page.evaluate("document.querySelector('#unroll-list button[data-scene=\"s2\"]').click()")
        status = page.page.locator("#unroll-status")
        page.page.wait_for_function("document.getElementById('unroll-status').textContent")
        assert status.text_content() == ("The panorama of \u2068" + RLO
                                         + "\u2069 could not be loaded.")
        assert [e for e in page.errors if "ERR_FILE_NOT_FOUND" not in e] == [], page.errors
    finally:
        page.close()

FIREFOX = shutil.which("firefox-esr") or shutil.which("firefox")
# A new profile's first start does no first-run work and no networking (there is none
# here, and a stalled lookup can hold up a run): no welcome, update or privacy pages, no
# default-browser check, telemetry, studies, updates, remote settings or safe browsing.
FIREFOX_PREFS = {
    "browser.shell.checkDefaultBrowser": False,
    "browser.startup.homepage_override.mstone": "ignore",
    "browser.startup.page": 0,
    "startup.homepage_welcome_url": "about:blank",
    "startup.homepage_welcome_url.additional": "",
    "browser.aboutwelcome.enabled": False,
    "trailhead.firstrun.didSeeAboutWelcome": True,
    "browser.sessionstore.resume_from_crash": False,
    "toolkit.startup.max_resumed_crashes": -1,
    "datareporting.policy.dataSubmissionEnabled": False,
    "datareporting.policy.dataSubmissionPolicyBypassNotification": True,
    "datareporting.policy.firstRunURL": "",
    "datareporting.healthreport.uploadEnabled": False,
    "toolkit.telemetry.enabled": False,
    "toolkit.telemetry.unified": False,
    "toolkit.telemetry.archive.enabled": False,
    "toolkit.telemetry.newProfilePing.enabled": False,
    "toolkit.telemetry.firstShutdownPing.enabled": False,
    "toolkit.telemetry.shutdownPingSender.enabled": False,
    "toolkit.telemetry.server": "",
    "app.update.disabledForTesting": True,
    "app.update.auto": False,
    "app.normandy.enabled": False,
    "app.normandy.api_url": "",
    "app.shield.optoutstudies.enabled": False,
    "extensions.update.enabled": False,
    "extensions.getAddons.cache.enabled": False,
    "extensions.systemAddon.update.enabled": False,
    "media.gmp-manager.updateEnabled": False,
    "browser.safebrowsing.malware.enabled": False,
    "browser.safebrowsing.phishing.enabled": False,
    "browser.safebrowsing.downloads.enabled": False,
    "browser.safebrowsing.blockedURIs.enabled": False,
    "services.settings.server": "data:,#remote-settings-dummy/v1",
    "browser.region.network.url": "",
    "browser.region.update.enabled": False,
    "geo.provider.network.url": "",
    "browser.search.update": False,
    "network.captive-portal-service.enabled": False,
    "network.connectivity-service.enabled": False,
    "network.dns.disablePrefetch": True,
    "network.predictor.enabled": False,
    "network.prefetch-next": False,
    "network.trr.mode": 5,
    "browser.newtabpage.enabled": False,
    "browser.pagethumbnails.capturing_disabled": True,
    "identity.fxaccounts.enabled": False,
}
FIREFOX_BUDGET = 150  # seconds for the whole test, retries included
FIREFOX_WARM_UP, FIREFOX_SHOT = 60, 15  # at most, each run; here ~4 s cold, ~1 s warm
# On a fresh Debian the tour's screenshot hangs now and then (3 runs in 12 in one check, a
# plain page never): a fresh profile each attempt, four attempts within the budget.
FIREFOX_ATTEMPTS = 4


def firefox_profile(path):
    path.mkdir()
    (path / "user.js").write_text("".join(f"user_pref({json.dumps(k)}, {json.dumps(v)});\n"
                                          for k, v in FIREFOX_PREFS.items()))
    return path


def firefox_screenshot(profile, url, shot, timeout, home):
    """One headless Firefox screenshot run: its exit code, or None if killed at `timeout`.

    Firefox runs in a session of its own, so that a hang is ended with its child
    processes, and writes to a file, not a pipe that a stray child could hold open."""
    env = dict(os.environ, HOME=str(home), MOZ_CRASHREPORTER_DISABLE="1",
               MOZ_REMOTE_SETTINGS_DEVTOOLS="1")  # else the dummy settings server is ignored
    for var in ("XDG_CACHE_HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME"):
        env.pop(var, None)  # all of Firefox's state under this HOME, none in the user's
    with open(profile.with_suffix(".log"), "ab") as log:
        proc = subprocess.Popen([FIREFOX, "--headless", "--no-remote", "--profile", str(profile),
                                 "--window-size=800,500", "--screenshot", str(shot), url],
                                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=env, start_new_session=True)
        try:
            return proc.wait(timeout=max(1.0, timeout))
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # not yet reaped: the group is still ours
            proc.wait()
            return None


def log_tail(profile, lines=15):
    log = profile.with_suffix(".log")
    text = log.read_text(errors="replace") if log.exists() else ""
    return "\n".join(text.splitlines()[-lines:]) or "(no output)"


@pytest.mark.skipif(FIREFOX is None, reason="needs Debian's firefox-esr")
def test_firefox_draws_the_tour_from_file_url(bundle, tmp_path):
    """Firefox headless (here without WebGL, so on the viewer's CPU fallback).

    A first start once hung until the timeout, right after installing Firefox; so each
    attempt warms a new profile up on a blank page first, a run that hangs is killed and
    retried once on a fresh profile, and the whole test is bounded by FIREFOX_BUDGET."""
    import cv2
    world, out = bundle
    home = tmp_path / "home"
    home.mkdir()
    shot = tmp_path / "shot.png"
    deadline = time.monotonic() + FIREFOX_BUDGET
    attempts, started = [], False
    for attempt in range(1, FIREFOX_ATTEMPTS + 1):
        if time.monotonic() > deadline - 5:
            break
        profile = firefox_profile(tmp_path / f"profile{attempt}")
        t0 = time.monotonic()
        warm = firefox_screenshot(profile, "about:blank", tmp_path / "blank.png",
                                  min(FIREFOX_WARM_UP, deadline - t0), home)
        t1 = time.monotonic()
        rc, started = None, started or warm is not None
        if warm is not None:
            rc = firefox_screenshot(profile, (out / "index.html").as_uri(), shot,
                                    min(FIREFOX_SHOT, deadline - t1), home)
        tour = "not run" if warm is None else "timed out" if rc is None else f"rc {rc}"
        attempts.append(f"attempt {attempt}: warm-up {'timed out' if warm is None else 'ok'} "
                        f"in {t1 - t0:.1f} s, tour {tour} in {time.monotonic() - t1:.1f} s")
        if rc is not None:
            break
    report = "; ".join(attempts) + "\nFirefox's output:\n" + log_tail(profile)
    if not started:  # not even a blank page: Firefox itself, not the tour
        pytest.skip("headless Firefox does not start here: " + report)
    assert rc is not None, "Firefox started but never finished the tour's screenshot: " + report
    assert rc == 0, report
    img = cv2.imread(str(shot))
    assert img is not None and img.std() > 10, report
    # The first view looks 15° down (the floor's hotspots in sight).
    expected = perspective_view(world.scenes["s1"].panorama.get(), 0.0, -15.0, 90.0, 800, 500)
    band = (slice(200, 300), slice(450, 600))
    assert np.abs(img[band].mean(axis=(0, 1)) - expected[band].mean(axis=(0, 1))).max() < 15


@pytest.fixture(scope="module")
def served(tmp_path_factory, bundle):
    """Pannellum and Marzipano exports (they need http) behind `unroll serve`'s server: the
    Pannellum tour as a folder, the Marzipano one as a zip; and our own tour as a zip."""
    import threading

    from editor.cli.serve import make_server
    world, _ = bundle
    root = tmp_path_factory.mktemp("served")
    servers = {"pannellum": make_server(tours.export_world(world, root / "p", "pannellum"), 0),
               "marzipano": make_server(tours.export_world(world, root / "m", "marzipano",
                                                           as_zip=True), 0),
               "web": make_server(tours.export_world(world, root / "w", "web", as_zip=True), 0)}
    for server in servers.values():
        threading.Thread(target=server.serve_forever, daemon=True).start()
    yield world, {fmt: server.url for fmt, server in servers.items()}
    for server in servers.values():
        server.shutdown()
        server.server_close()


def real_errors(page):
    return [e for e in page.errors if "favicon" not in e and "404" not in e]


def test_web_tour_runs_through_unroll_serve(browser, served):
    """The viewer's scripts, each a same-origin request to a server that refuses other
    origins' pages (and marks its files same-origin only), as from file://."""
    from editor.tours.unroll_web import VIEWER_SCRIPTS
    _, urls = served
    page = Page(browser, f"{urls['web']}index.html")
    try:
        state = page.page.evaluate("UnrollViewer.state()")
        assert state["scene"] == "s1" and state["webgl"] and not state["loading"]
        assert page.page.evaluate("document.body.dataset.ready") == "1"
        srcs = page.page.evaluate("[...document.scripts].filter(s => s.src).map(s => s.src)")
        assert [u for u in srcs if not u.startswith(urls["web"] + "scenes/")] == \
            [urls["web"] + name for name in VIEWER_SCRIPTS]
        assert page.screenshot().std() > 10
        assert not real_errors(page), page.errors  # the browser's own /favicon.ico aside
        assert all(u.startswith((urls["web"], "data:")) for u in page.requests), page.requests
    finally:
        page.close()


# Marzipano's own signal that the view is on screen: its stage's renderComplete, stable (all
# tiles of the view loaded), once the first scene's fade-in has ended. `params`, if any, are
# set first; a render is asked for, so a view already still answers too.
MARZIPANO_STILL = """params => new Promise(done => {
  const scene = tour.scenes.s1.scene, viewer = scene.viewer(), stage = viewer.stage();
  const still = stable => {
    if (!stable || scene.listLayers()[0].effects().opacity !== 1) return;
    stage.removeEventListener("renderComplete", still);
    done();
  };
  stage.addEventListener("renderComplete", still);
  if (params) tour.scenes.s1.view.setParameters(params);
  viewer.renderLoop().renderOnNextFrame();
})"""


def test_marzipano_export_runs_in_marzipano(browser, served):
    """Marzipano itself renders our cube tiles as our own renderer sees the panorama."""
    import math
    world, urls = served
    page = Page(browser, f"{urls['marzipano']}index.html")
    try:
        page.page.evaluate(MARZIPANO_STILL, None)
        hotspot = page.page.locator('button.link-hotspot[data-scene="s2"]')
        assert hotspot.bounding_box()["y"] > 250  # on the floor: Marzipano's + pitch is down
        page.page.add_style_tag(content=".link-hotspot, #title { display: none !important; }")
        pano = world.scenes["s1"].panorama.get()
        hfov = math.degrees(2 * math.atan(math.tan(math.radians(45)) * 800 / 500))
        for yaw, pitch in [(0, 0), (90, 0), (200, 10), (30, 70), (-40, -80)]:
            page.page.evaluate(MARZIPANO_STILL, {"yaw": math.radians(yaw),
                                                 "pitch": -math.radians(pitch), "fov": math.pi / 2})
            shot = page.screenshot().astype(int)
            expected = perspective_view(pano, yaw, pitch, hfov, 800, 500)
            assert np.abs(shot - expected).mean() < 4, (yaw, pitch)  # faces oriented right
        page.page.locator("style").last.evaluate("s => s.remove()")
        hotspot.click()
        page.page.wait_for_function("document.body.dataset.scene === 's2'", timeout=5000)
        assert not real_errors(page), page.errors
    finally:
        page.close()


def test_pannellum_export_runs_in_pannellum(browser, served):
    world, urls = served
    page = Page(browser, f"{urls['pannellum']}index.html")
    try:
        page.page.wait_for_selector(".pnlm-hotspot-base", timeout=10000)
        # Pannellum hides its load box when the panorama is in; its next frames draw it.
        page.page.wait_for_function("document.querySelector('.pnlm-load-box').style.display "
                                    "=== 'none'", timeout=10000)
        page.next_frames()
        assert page.screenshot().std() > 10
        assert page.page.locator(".pnlm-title-box").text_content() == "Start"
        assert not real_errors(page), page.errors
    finally:
        page.close()
