"""The web tour through the depth, in headless Chromium from file://: free-viewpoint views
against the editor's own rendering and the demo world's true view, walks through the
meshes, VR through a fake navigator.xr, and the CPU fallback without WebGL."""

import base64

import cv2
import numpy as np
import pytest

from editor.ops import spawn, worlds
from editor.geometry import synth
from editor import tours
from editor.world.model import ImageRef
from editor.geometry.perspective import perspective_coords, perspective_view
from editor.geometry.walk import DepthSurface, free_view
from tests.browser.test_browser import CHROMIUM, Page

playwright = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium")
WIDTH, NORTH = 1024, 0.35  # the panoramas' width; s2 stands this far north of s1
VIEW = (800, 500)


@pytest.fixture(scope="module")
def depth_world():
    """s1 at the origin and s2 north of it, each with its true panorama and depth; s3 east,
    spawned without depth (a scene the viewer draws through the floor proxy)."""
    here, north = synth.render_demo(0.0, 0.0, WIDTH), synth.render_demo(NORTH, 0.0, WIDTH)
    world = worlds.world_from_panorama(here.image, "Depth world", "", "test")
    world.update_scene("s1", depth=ImageRef(here.depth), depth_origin="exact")
    for yaw in (0.0, 90.0):
        spawn.apply_spawn(world, spawn.spawn_scene(here.image,
                                                   spawn.SpawnRequest("s1", yaw, NORTH)))
    world.update_scene("s2", panorama=ImageRef(north.image), depth=ImageRef(north.depth),
                       depth_origin="exact")
    assert world.scenes["s2"].position == pytest.approx((NORTH, 0.0))
    assert world.scenes["s3"].depth is None
    return world, {"s1": here, "s2": north}


@pytest.fixture(scope="module")
def depth_tour(depth_world, tmp_path_factory):
    world, _ = depth_world
    return tours.export_world(world, tmp_path_factory.mktemp("depth") / "tour", "web")


def mean_error(a, b):
    return float(np.abs(a.astype(np.float64) - b).mean())


def offline(page):
    return all(u.startswith(("file://", "data:")) for u in page.requests)


def canvas_image(page):
    """The canvas as drawn by the last frame (read between frames, so it matches the
    viewer's state read in the same call)."""
    return decoded(page.page.evaluate("() => ({state: UnrollViewer.state(), "
                                      "png: document.getElementById('unroll-canvas').toDataURL()})"))


# The first frame of a walk past `along` (its progress s), read in the task that sees it.
WALK_FRAME = """along => new Promise(done => {
  const look = () => {
    const state = UnrollViewer.state();
    if (state.walking && !(state.drawn.s > along)) { requestAnimationFrame(look); return; }
    done({state: state, png: document.getElementById('unroll-canvas').toDataURL()});
  };
  look();
})"""


def decoded(got):
    data = base64.b64decode(got["png"].split(",", 1)[1])
    return got["state"], cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


@pytest.mark.parametrize("scene, at, yaw, pitch", [
    ("s1", (0.15, 0.12), 30.0, -10.0),
    ("s2", (0.22, -0.1), 200.0, -5.0),
])
def test_free_viewpoint_link_sees_through_the_depth(browser, depth_world, depth_tour, scene,
                                                    at, yaw, pitch):
    """From (X, Y) the tour's view is closer to the true view there, and to the editor's
    own rendering of that position, than the plain panorama seen from the scene's centre."""
    world, renders = depth_world
    hfov, (w, h) = 90.0, VIEW
    link = (f"#scene={scene}&at={at[0]},{at[1]}&yaw={yaw}&pitch={pitch}&hfov={hfov}&ui=0")
    page = Page(browser, (depth_tour / "index.html").as_uri() + link)
    try:
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=20000)
        assert page.page.evaluate("UnrollViewer.state().depth")
        # Drawn with its neighbour (the other scene with depth) once that has loaded.
        page.page.wait_for_function("UnrollViewer.state().settled && "
                                    "UnrollViewer.state().neighbours === 1", timeout=20000)
        assert not page.page.locator("#unroll-panel").is_visible()  # ui=0: no overlay
        assert not page.page.locator("button.unroll-hotspot").first.is_visible()
        shot = page.screenshot()
        assert shot.shape[:2] == (h, w)
        assert not page.errors, page.errors
        assert offline(page), page.requests
    finally:
        page.close()
    pano, depth = renders[scene].image, renders[scene].depth
    offset = (at[0] - world.scenes[scene].position[0], at[1] - world.scenes[scene].position[1])
    editor = free_view(pano, DepthSurface.of(depth), offset, yaw, pitch, hfov, w, h)
    truth = perspective_view(synth.render_demo(at[0], at[1], WIDTH).image, yaw, pitch, hfov, w, h)
    plain = perspective_view(pano, yaw, pitch, hfov, w, h)
    ours, baseline = mean_error(shot, truth), mean_error(plain, truth)
    print(f"{scene} at {at}: mean abs error vs truth {ours:.2f} (plain {baseline:.2f}, "
          f"editor {mean_error(editor, truth):.2f}); vs editor {mean_error(shot, editor):.2f} "
          f"(plain {mean_error(plain, editor):.2f})")
    assert ours < 0.6 * baseline
    assert mean_error(shot, editor) < 0.6 * mean_error(plain, editor)


def test_walking_through_depth_moves_through_the_meshes(browser, depth_world, depth_tour):
    """Mid-walk frames show the world from where the eye is, closer to the truth there than
    the plain cross-fade of the two panoramas a fade-only walk would show."""
    world, renders = depth_world
    page = Page(browser, (depth_tour / "index.html").as_uri())
    try:
        assert page.page.evaluate("UnrollViewer.state().pitch") == -15  # a little down
        assert page.page.locator("#unroll-vr").is_hidden()  # no immersive-vr here
        page.page.evaluate("UnrollViewer.walkDuration = 6000; UnrollViewer.setView(20, -20, 90)")
        page.page.locator('button.unroll-hotspot[data-scene="s2"]').click()
        page.page.wait_for_function("document.body.dataset.walking === 'true'", timeout=3000)
        frames = []
        for along in np.arange(0.05, 1, 0.05):  # a frame past each twentieth of the walk
            state, image = decoded(page.page.evaluate(WALK_FRAME, along))
            if not state["walking"]:
                break
            frames.append((state["drawn"], image))
        page.page.wait_for_function("document.body.dataset.scene === 's2'", timeout=10000)
        walk_frames = page.page.evaluate("UnrollViewer.state().walkFrames")
        assert not page.errors, page.errors
        assert offline(page), page.requests
    finally:
        page.close()
    assert walk_frames >= 5
    mids = [(d, img) for d, img in frames if d and "s" in d and 0.3 < d["s"] < 0.7]
    assert mids, [d for d, _ in frames]
    (w, h), here, north = VIEW, renders["s1"].image, renders["s2"].image
    for drawn, image in mids[:3]:
        x, y = drawn["eye"]  # s1 stands at the origin: its frame is the world's
        truth = perspective_view(synth.render_demo(x, y, WIDTH).image, 20, -20, 90, w, h)
        fade = cv2.addWeighted(perspective_view(here, 20, -20, 90, w, h), 1 - drawn["mix"],
                               perspective_view(north, 20, -20, 90, w, h), drawn["mix"], 0)
        ours, faded = mean_error(image, truth), mean_error(fade, truth)
        print(f"s {drawn['s']:.2f} mix {drawn['mix']:.2f}: {ours:.2f} against a fade's {faded:.2f}")
        assert ours < 0.8 * faded


def test_stepping_inside_a_scene_moves_the_eye(browser, depth_tour):
    page = Page(browser, (depth_tour / "index.html").as_uri())
    try:
        page.page.evaluate("UnrollViewer.setView(90, -10, 90)")
        _, before = canvas_image(page)
        page.page.locator("#unroll-canvas").focus()
        for _ in range(5):
            page.page.keyboard.press("w")
        page.page.keyboard.press("Shift+ArrowLeft")
        page.settle()  # the steps drawn
        state, after = canvas_image(page)
        assert state["eye"] == pytest.approx([0.02, 0.1], abs=1e-9)  # east, then a step north
        assert state["yaw"] == 90 and state["scene"] == "s1"  # Shift+arrow steps, not turns
        assert mean_error(before, after) > 2  # parallax, not the same picture
        assert not page.errors, page.errors
    finally:
        page.close()


FAKE_XR = """
(() => {
  const log = window.__xr = {requested: null};
  const matrix = (x) => { const m = new Float32Array(16); m[0] = m[5] = m[10] = m[15] = 1;
                          m[12] = x; return m; };
  const projection = (tanX, tanY) => { const n = 0.05, f = 1e5, m = new Float32Array(16);
    m[0] = 1 / tanX; m[5] = 1 / tanY; m[10] = -(f + n) / (f - n); m[11] = -1;
    m[14] = -2 * f * n / (f - n); return m; };
  class Layer {
    constructor(session, gl) { this.gl = gl; this.framebuffer = null; }
    getViewport(view) { const c = this.gl.canvas, w = c.width / 2;
      return {x: view.eye === "left" ? 0 : w, y: 0, width: w, height: c.height}; }
  }
  window.XRWebGLLayer = Layer;
  // With no device, Chromium's own makeXRCompatible never settles: the fake device's does.
  WebGLRenderingContext.prototype.makeXRCompatible = () => Promise.resolve();
  const pointer = {handedness: "right", targetRayMode: "tracked-pointer", targetRaySpace: {},
                   matrix: matrix(0)};
  class Session extends EventTarget {
    constructor() { super(); this.inputSources = [pointer]; this.renderState = {}; }
    updateRenderState(s) { Object.assign(this.renderState, s); }
    requestReferenceSpace(kind) { log.space = kind; return Promise.resolve({kind: kind}); }
    requestAnimationFrame(cb) { return setTimeout(() => cb(performance.now(), frame), 20); }
    end() { this.dispatchEvent(new Event("end")); return Promise.resolve(); }
  }
  const session = new Session();
  const views = ["left", "right"].map((eye) => {
    const x = (eye === "left" ? -1 : 1) * 0.032;  // metres: half a typical IPD
    return {eye: eye, projectionMatrix: projection(1, 1.25),
            transform: {matrix: matrix(x), inverse: {matrix: matrix(-x)}}};
  });
  const frame = {session: session, getViewerPose: () => ({views: views}),
                 getPose: (space) => space === pointer.targetRaySpace ?
                   {transform: {matrix: pointer.matrix}} : null};
  Object.assign(log, {session: session, frame: frame, pointer: pointer});
  Object.defineProperty(navigator, "xr", {configurable: true, value: {
    isSessionSupported: (mode) => Promise.resolve(mode === "immersive-vr"),
    requestSession: (mode) => { log.requested = mode; return Promise.resolve(session); }}});
})();
"""

# Hold the fake controller at `at` (metres, WebXR's frame) and aim it along `dir`.
AIM = """([dir, at]) => {
  const n = Math.hypot(...dir), z = dir.map(v => -v / n);
  const x = [-z[2], 0, z[0]].map(v => v / Math.hypot(z[2], z[0]));  // (0, 1, 0) × z
  const y = [z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]];
  __xr.pointer.matrix = new Float32Array([...x, 0, ...y, 0, ...z, 0, ...at, 1]);
}"""

# Aim the fake controller along `dir` from the eye and select.
SELECT_ALONG = """dir => {
  (""" + AIM + """)([dir, [0, 0, 0]]);
  const e = new Event("select");
  e.inputSource = __xr.pointer; e.frame = __xr.frame;
  __xr.session.dispatchEvent(e);
}"""


def test_vr_draws_both_eyes_and_select_on_a_hotspot_walks(browser, depth_tour):
    page = Page(browser, (depth_tour / "index.html").as_uri(), FAKE_XR)
    try:
        page.page.evaluate("UnrollViewer.setView(0, -15, 90)")
        button = page.page.locator("#unroll-vr")
        button.wait_for(state="visible", timeout=3000)  # offered: immersive-vr is supported
        assert button.text_content() == "Enter VR"
        button.click()
        page.page.wait_for_function("UnrollViewer.state().xr.frames >= 3", timeout=10000)
        assert page.page.evaluate("__xr.requested") == "immersive-vr"
        assert page.page.evaluate("__xr.space") == "local"
        xr = page.page.evaluate("UnrollViewer.state().xr")
        assert xr["active"] and xr["views"] >= 2 * xr["frames"] - 2  # two views a frame
        _, image = canvas_image(page)
        left, right = image[:, :VIEW[0] // 2], image[:, VIEW[0] // 2:]
        assert left.std() > 10 and right.std() > 10  # both eyes drawn
        assert 0.3 < mean_error(left, right) < 25  # the same scene, seen from two eyes
        # The controller's ray, from the right hand: 3 m long, pale, when it points at nothing;
        # amber, ending on s2's disc, when it points there.
        hand = np.array([0.2, -0.4, -0.3])
        s2 = np.array([0.0, -1.6, -NORTH * 1.6 / 0.3])  # the eye 1.6 m above the floor
        for aim, lit, colour in [((0.5, -0.2, -1.0), None, (255, 242, 217)),
                                 (tuple(s2 - hand), "s2", (26, 140, 255))]:  # BGR
            page.page.evaluate(AIM, [list(aim), list(hand)])
            rays = page.page.evaluate("UnrollViewer.state().xr.rays")
            page.page.wait_for_function(f"UnrollViewer.state().xr.rays >= {rays + 4}")
            state, image = canvas_image(page)
            assert state["xr"]["pointing"] == lit
            direction = np.array(aim) / np.linalg.norm(aim)
            far = s2 if lit else hand + 3 * direction
            hits = []
            for side, x in (("left", -0.032), ("right", 0.032)):  # both eyes
                eye = image[:, :VIEW[0] // 2] if side == "left" else image[:, VIEW[0] // 2:]
                ray = np.all(np.abs(eye.astype(int) - colour) <= 3, axis=2)
                for s in (0.3, 0.5, 0.7):  # points along the ray, in this eye
                    p = hand + s * (far - hand) - (x, 0, 0)
                    u = (p[0] / -p[2] + 1) / 2 * VIEW[0] / 2
                    v = (1 - p[1] / (-p[2] * 1.25)) / 2 * VIEW[1]
                    hits.append(ray[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4].any())
                assert 20 < ray.sum() < 2000  # a thin line, not a fill
            assert all(hits), hits
        # s2 stands 0.35 north, on the floor 0.3 below the eye; VR's −z is north here.
        frames = page.page.evaluate("UnrollViewer.state().xr.frames")
        page.page.evaluate(SELECT_ALONG, [0.0, -0.3, -0.6])  # well off it: nothing
        page.page.wait_for_function(  # a VR frame since, and no scene loading for a walk
            f"UnrollViewer.state().xr.frames > {frames} && UnrollViewer.state().loading === 0")
        assert not page.page.evaluate("UnrollViewer.state().walking")
        page.page.evaluate(SELECT_ALONG, [0.0, -0.3, -NORTH])
        page.page.wait_for_function("document.body.dataset.scene === 's2'", timeout=10000)
        assert page.page.evaluate("UnrollViewer.state().xr.active")
        assert not page.errors, page.errors
        assert offline(page), page.requests
    finally:
        page.close()


NO_WEBGL = """
(() => {
  const get = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (kind, options) {
    return /webgl/.test(kind) ? null : get.call(this, kind, options);
  };
})();
"""


def test_cpu_fallback_draws_full_resolution_bilinear(browser, depth_world, depth_tour):
    """Without WebGL the plain panorama, at the canvas's full size and bilinear: it matches
    OpenCV's bilinear view far better than the old half-size nearest-pixel one did."""
    world, renders = depth_world
    link = "#scene=s1&at=0.2,0.1&yaw=30&pitch=-5&hfov=90&ui=0"
    page = Page(browser, (depth_tour / "index.html").as_uri() + link, NO_WEBGL)
    try:
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=20000)
        state = page.page.evaluate("UnrollViewer.state()")
        assert not state["webgl"] and state["eye"] == [0, 0]  # no parallax without WebGL
        size = page.page.evaluate("[document.getElementById('unroll-canvas').width, "
                                  "document.getElementById('unroll-canvas').height]")
        assert size == list(VIEW)
        shot = page.screenshot()
        assert not page.errors, page.errors
        assert offline(page), page.requests
    finally:
        page.close()
    pano = tours.import_tour(depth_tour).scenes["s1"].panorama.get()  # the tour's JPEG
    w, h = VIEW
    expected = perspective_view(pano, 30, -5, 90, w, h)
    # What the old fallback drew: the nearest pixel, on a half-size canvas stretched to fit.
    u, v = perspective_coords(pano.shape, 30, -5, 90, w // 2, h // 2)
    nearest = cv2.remap(pano, u, v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP)
    half = cv2.resize(nearest, (w, h), interpolation=cv2.INTER_LINEAR)
    ours, old = mean_error(shot, expected), mean_error(half, expected)
    assert shot.std() > 10
    print(f"CPU fallback: {ours:.3f} grey levels from OpenCV's bilinear view "
          f"(a half-size one: {old:.2f})")
    assert ours < 1.0 and ours < 0.5 * old


# A WebGL whose driver compiles (or links) none of our shaders: the viewer's own checks see
# the failure as they would a real one.
SHADERS_FAIL = """
(() => {
  const proto = WebGLRenderingContext.prototype, get = proto[METHOD];
  proto[METHOD] = function (object, name) {
    return name === this[STATUS] ? false : get.call(this, object, name);
  };
})();
"""


@pytest.mark.parametrize("method, status", [("getShaderParameter", "COMPILE_STATUS"),
                                            ("getProgramParameter", "LINK_STATUS")])
def test_failing_shaders_fall_back_to_the_2d_view(browser, depth_tour, method, status):
    """The plain panorama on the 2-D canvas, as without WebGL, on a canvas that still
    answers to the page's input."""
    link = "#scene=s1&at=0.2,0.1&yaw=30&pitch=-5&hfov=90&ui=0"
    init = SHADERS_FAIL.replace("METHOD", repr(method)).replace("STATUS", repr(status))
    page = Page(browser, (depth_tour / "index.html").as_uri() + link, init)
    try:
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=20000)
        state = page.page.evaluate("UnrollViewer.state()")
        assert not state["webgl"] and state["eye"] == [0, 0] and not state["depth"]
        canvas = page.page.locator("canvas#unroll-canvas")
        assert canvas.count() == 1 and canvas.get_attribute("tabindex") == "0"
        assert page.page.evaluate("[document.getElementById('unroll-canvas').width, "
                                  "document.getElementById('unroll-canvas').height]") == list(VIEW)
        shot = page.screenshot()
        canvas.focus()
        page.page.keyboard.press("ArrowRight")
        assert page.page.evaluate("UnrollViewer.state().yaw") > 30
        assert not page.errors, page.errors
        assert offline(page), page.requests
    finally:
        page.close()
    pano = tours.import_tour(depth_tour).scenes["s1"].panorama.get()  # the tour's JPEG
    assert mean_error(shot, perspective_view(pano, 30, -5, 90, *VIEW)) < 1.0


def missing_file_errors(page):
    """Console errors other than the browser's own for the file a test deleted."""
    return [e for e in page.errors if "ERR_FILE_NOT_FOUND" not in e]


@pytest.fixture
def broken_tour(depth_tour, tmp_path):
    """A copy of the depth tour, from which a test deletes files."""
    import shutil
    return shutil.copytree(depth_tour, tmp_path / "tour")


def test_a_missing_depth_is_drawn_through_the_proxy(browser, broken_tour):
    (broken_tour / "scenes" / "s1-depth.js").unlink()
    page = Page(browser, (broken_tour / "index.html").as_uri())
    try:
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=10000)
        state, image = canvas_image(page)
        assert state["scene"] == "s1" and not state["depth"]  # drawn, as a scene without
        assert image.std() > 10
        # A walk from it goes through the proxy, as from any scene without depth.
        page.page.evaluate("UnrollViewer.walkDuration = 300; UnrollViewer.setView(0, -25, 90)")
        page.page.locator('button.unroll-hotspot[data-scene="s2"]').click()
        page.page.wait_for_function("document.body.dataset.scene === 's2' && "
                                    "document.body.dataset.ready === '1'", timeout=10000)
        assert page.page.evaluate("UnrollViewer.state().depth")  # s2's own depth is there
        assert not missing_file_errors(page), page.errors
        assert offline(page), page.requests
    finally:
        page.close()


def test_a_missing_panorama_says_so(browser, broken_tour):
    (broken_tour / "scenes" / f"s2-{WIDTH}.js").unlink()
    page = Page(browser, (broken_tour / "index.html").as_uri())
    status = "document.getElementById('unroll-status').textContent"
    try:
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=10000)
        assert page.page.evaluate(status) == ""
        page.page.evaluate("UnrollViewer.setView(0, -25, 90)")
        page.page.locator('button.unroll-hotspot[data-scene="s2"]').click()
        page.page.wait_for_function(status, timeout=5000)
        assert page.page.evaluate(status) == "The panorama of \u2068Start → N\u2069 could not be loaded."
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=5000)
        state = page.page.evaluate("UnrollViewer.state()")
        assert state["scene"] == "s1" and not state["walking"]  # still where it was
        page.page.evaluate("location.hash = '#scene=s3'")  # and it goes on working
        page.page.wait_for_function("document.body.dataset.scene === 's3'", timeout=5000)
        assert page.page.evaluate(status) == ""
        assert not missing_file_errors(page), page.errors
    finally:
        page.close()


def test_a_missing_start_panorama_says_so(browser, broken_tour):
    (broken_tour / "scenes" / f"s1-{WIDTH}.js").unlink()
    page = Page(browser, (broken_tour / "index.html").as_uri())
    try:
        page.page.wait_for_function("document.getElementById('unroll-status').textContent",
                                    timeout=5000)
        assert "could not be loaded" in page.page.locator("#unroll-status").text_content()
        assert page.page.evaluate("document.body.dataset.ready") is None  # nothing drawn
        assert not missing_file_errors(page), page.errors
    finally:
        page.close()


def test_a_lost_webgl_context_is_restored_and_redrawn(browser, depth_tour):
    page = Page(browser, (depth_tour / "index.html").as_uri())
    try:
        page.page.evaluate("UnrollViewer.setView(30, -10, 90)")
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=10000)
        page.settle()  # the view set above drawn
        _, before = canvas_image(page)
        page.page.evaluate("""() => new Promise(done => {
            const canvas = document.getElementById('unroll-canvas');
            window.__lose = canvas.getContext('webgl').getExtension('WEBGL_lose_context');
            canvas.addEventListener('webglcontextlost', () => setTimeout(done, 50), {once: true});
            __lose.loseContext(); })""")
        assert page.page.evaluate("document.body.dataset.ready") is None  # nothing on screen
        page.page.evaluate("__lose.restoreContext()")  # refused unless the loss was handled
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=10000)
        state, after = canvas_image(page)
        assert state["depth"] and after.std() > 10
        assert mean_error(before, after) < 1, mean_error(before, after)
        assert not page.errors, page.errors
    finally:
        page.close()


def test_a_far_free_viewpoint_is_pulled_back(browser, depth_tour):
    """`at` is bounded, as stepping is: the eye at most 0.3 from the viewpoint, in the
    direction asked for, and stepping keeps it there."""
    link = "#scene=s1&at=1e308,1e308&yaw=45&pitch=-10&hfov=90"
    page = Page(browser, (depth_tour / "index.html").as_uri() + link)
    try:
        page.page.wait_for_function("document.body.dataset.ready === '1'", timeout=10000)
        state, image = canvas_image(page)
        assert state["eye"] == pytest.approx([0.3 / 2 ** 0.5] * 2)
        assert image.std() > 10  # a view, not a black (NaN) frame
        page.page.locator("#unroll-canvas").focus()
        page.page.keyboard.press("w")  # further out along the view: held at the bound
        page.settle()
        eye = page.page.evaluate("UnrollViewer.state().eye")
        assert np.hypot(*eye) == pytest.approx(0.3)
        page.page.keyboard.press("s")
        page.settle()
        eye = page.page.evaluate("UnrollViewer.state().eye")
        assert np.hypot(*eye) == pytest.approx(0.28)
        assert not page.errors, page.errors
    finally:
        page.close()
