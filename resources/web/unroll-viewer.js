/* Unroll web viewer (Unroll.Viewer): a small 360° tour player that draws each scene as a
 * mesh through its depth, walks through the meshes, steps inside a scene, and runs in VR.
 * No network, no dependencies; from file:// too, so its parts are plain scripts on the
 * namespace window.Unroll (module scripts are refused there), loaded in order by
 * index.html: geometry, loader, renderer, flat, xr, ui, and this one last. Here: what is
 * shown and from where, walks, steps, links, and the page's viewer, window.UnrollViewer
 * (the scenes' scripts hand over through it; the tests read its state()).
 *
 * Conventions as in the editor: yaw 0 at the image centre, east positive; world x =
 * north, y = east, z = up; links carry the yaw and distance to the neighbour; the eye is
 * at z = 0, the floor at −camera_height. What Python decides (the camera height, the depth
 * coding) comes in the world's JSON, never copied here.
 */
(function (Unroll) {
  "use strict";
  var G = Unroll.geometry;
  var DEG = Math.PI / 180;
  var FIRST_PITCH = -15;     // the first view looks a little down, at the floor's hotspots
  // The eye goes at most this far from the viewpoint (world units), stepping or by a link's
  // `at`: farther, one panorama's depth shows more stretched disocclusion than scene, and
  // the neighbours (a grid step, 0.35, away) see that place better.
  var STEP_LIMIT = 0.3;

  /* The viewer of `world` (the bundle's JSON) in `container`, which holds index.html's
   * markup; the page's state (data-scene, data-ready, data-walking, unroll-no-ui) is set on
   * it. Returns its facade; start() shows the scene the address asks for. */
  function Viewer(container, world) {
    var scenes = Object.create(null);
    world.scenes.forEach(function (s) { scenes[s.id] = s; });
    var page = Unroll.ui.parts(container);
    var view = {yaw: 0, pitch: FIRST_PITCH, hfov: 90};
    // What is on screen: the scene, the eye's offset from its viewpoint, a walk under way.
    var place = {scene: null, eye: [0, 0], walk: null};
    var stats = {frames: 0, walkFrames: 0, drawn: null};
    var renderer = Unroll.renderer.create(page.canvas, world, {lost: lost, restored: draw}) ||
                   Unroll.flat.create(page.canvas, world);
    var canvas = page.canvas = renderer.canvas;  // the 2-D view may have replaced it
    var loader = Unroll.loader.create(world, renderer);
    renderer.source = loader;
    var facade = {
      image: loader.receiveImage, depth: loader.receiveDepth, state: state, setView: setView,
      step: stepEye, start: start,
      walkDuration: 900  // ms
    };
    var ui = Unroll.ui.create(page, world, view, {
      show: function (id) { show(id); }, walkTo: walkTo, setView: setView, step: stepEye,
      toggleVR: function () { xr.toggle(); }
    });
    var xr = Unroll.xr.create(renderer, world, {
      place: place, view: view, hotspots: ui.hotspots, select: walkTo,
      advance: function (now) { if (place.walk) advanceWalk(now); },
      offered: ui.vrOffered, started: ui.vrStarted, failed: ui.vrFailed,
      ended: function () { ui.vrEnded(); redraw(); },
      drawn: function (views) {
        if (place.scene) stats.drawn = {scene: place.scene, eye: place.eye.slice(), views: views};
      }
    });

    /* Nothing is drawn, and `data-ready` is withdrawn, until the context is restored. */
    function lost() {
      delete container.dataset.ready;
      xr.end();
    }

    // -- drawing ---------------------------------------------------------------------------
    function fitCanvas() {
      var w = canvas.clientWidth, h = canvas.clientHeight, dpr = window.devicePixelRatio || 1;
      var W = Math.max(2, Math.round(w * dpr)), H = Math.max(2, Math.round(h * dpr));
      if (canvas.width !== W || canvas.height !== H) { canvas.width = W; canvas.height = H; }
    }

    function draw() {
      if (!place.scene || !loader.image(place.scene) || xr.active() || renderer.lost) return;
      fitCanvas();
      var b = G.basis(view.yaw, view.pitch);
      var f = G.frustum(view.hfov, canvas.clientWidth, canvas.clientHeight);
      renderer.draw(place, b, f);
      ui.placeHotspots(place, b, f);
      drawn();
    }

    /* What the last frame showed (the tests read it), and `data-ready` once a still view is
     * on screen. */
    function drawn() {
      stats.frames++;
      var w = place.walk;
      stats.drawn = w ? {scene: place.scene, target: w.target, s: w.s, mix: w.mix,
                         eye: w.eyeA.slice()} : {scene: place.scene, eye: place.eye.slice()};
      if (w && w.s > 0 && w.s < 1) stats.walkFrames++;
      if (!w) container.dataset.ready = "1";
    }

    var pending = false;
    function redraw() {
      if (pending) return;
      pending = true;
      requestAnimationFrame(function () { pending = false; draw(); });
    }

    function setView(yaw, pitch, hfov) {
      view.yaw = ((yaw + 180) % 360 + 360) % 360 - 180;
      view.pitch = Math.max(-89.9, Math.min(89.9, pitch));
      if (hfov !== undefined) view.hfov = Math.max(20, Math.min(130, hfov));
      redraw();
    }

    // -- scenes ----------------------------------------------------------------------------
    /* Each navigation takes a ticket; a load that finishes after a newer one began is
     * dropped, so the last thing asked for is what is shown. */
    var navigation = 0;

    function linksFrom(id) { return world.links.filter(function (l) { return l.from === id; }); }

    function stopWalk() {
      place.walk = null;
      delete container.dataset.walking;
    }

    /* A scene's panorama cannot be had: the view stays where it was (the link back to it
     * in the address, `data-ready` again once it is redrawn). */
    function unavailable(id) {
      ui.unavailable(id);
      if (!place.scene) return;
      if (sceneInHash() !== place.scene) {
        history.replaceState(null, "", "#scene=" + encodeURIComponent(place.scene));
      }
      draw();
    }

    /* Show scene `id`; `at` (optional) is the eye's offset from its viewpoint. Any walk
     * under way is given up: what was chosen last wins. */
    function show(id, at) {
      if (!scenes[id]) id = world.start;
      var ticket = ++navigation;
      if (place.walk) stopWalk();
      delete container.dataset.ready;
      loader.load(id, function (ok) {
        if (ticket !== navigation) return;
        if (!ok) { unavailable(id); return; }
        place.scene = id;
        place.eye = at && renderer.webgl ? clampStep(at, STEP_LIMIT) : [0, 0];
        ui.say("");
        container.dataset.scene = id;
        if (sceneInHash() !== id) history.replaceState(null, "", "#scene=" + encodeURIComponent(id));
        ui.showScene(id);
        draw();  // at once: the first frame is there by the time the page has loaded
        // The neighbours: a walk's next scene, and drawn with this one where it saw less.
        linksFrom(id).forEach(function (l) {
          if (scenes[l.to]) loader.load(l.to, function (ok) {
            if (ok && ticket === navigation) redraw();
          });
        });
      });
    }

    function smooth(t) { t = Math.min(Math.max(t, 0), 1); return t * t * (3 - 2 * t); }

    /* Walk along a link: through both depths the eye goes the link's whole length; through
     * a proxy (a unit sphere) it must stay inside it, as in the editor. */
    function walkTo(link) {
      if (place.walk) return;
      var ticket = ++navigation;
      loader.load(link.to, function (ok) {
        if (ticket !== navigation) return;
        if (!ok) { unavailable(link.to); return; }
        var depths = loader.hasDepth(place.scene) && loader.hasDepth(link.to);
        var dist = depths ? link.distance : Math.min(link.distance, 0.9), a = link.yaw * DEG;
        var eye = place.eye;
        var w = place.walk = {target: link.to, d: [dist * Math.cos(a), dist * Math.sin(a)],
                              from: eye.slice(), t0: performance.now(), s: 0, mix: 0,
                              eyeA: eye.slice(), eyeB: [0, 0]};
        advanceWalk(w.t0);
        container.dataset.walking = "true";
        (function step() {  // this walk's frames only: a new one runs its own
          if (place.walk !== w) return;
          advanceWalk(performance.now());
          draw();
          if (place.walk === w) requestAnimationFrame(step);
        })();
      });
    }

    /* The walk at time `now` (both the page's frames and a VR session's call it); at its end
     * the destination is shown from its viewpoint. */
    function advanceWalk(now) {
      var w = place.walk, t = Math.min((now - w.t0) / facade.walkDuration, 1);
      w.s = smooth(t);
      w.mix = smooth((t - 0.25) / 0.6);
      for (var k = 0; k < 2; k++) {
        w.eyeA[k] = w.from[k] + w.s * (w.d[k] - w.from[k]);
        w.eyeB[k] = w.eyeA[k] - w.d[k];
      }
      if (t < 1) return;
      stopWalk();
      show(w.target);
    }

    // -- stepping inside a scene -------------------------------------------------------------
    /* `at` pulled back to within `limit` of the viewpoint, in its direction. Scaled first,
     * so that offsets too large for Float32 (or for hypot) come back finite. */
    function clampStep(at, limit) {
      var m = Math.max(Math.abs(at[0]), Math.abs(at[1]));
      if (!(m > 0)) return [0, 0];
      var u = [at[0] / m, at[1] / m], r = Math.hypot(u[0], u[1]);
      if (m * r <= limit) return [at[0], at[1]];
      return [u[0] / r * limit, u[1] / r * limit];
    }

    /* Move the eye `forward` and `rightward` of where the view looks (parallax through the
     * depth; a scene without depth has the floor proxy's). */
    function stepEye(forward, rightward) {
      if (!renderer.webgl || place.walk || !place.scene) return;
      var y = view.yaw * DEG, eye = place.eye;
      place.eye = clampStep([eye[0] + forward * Math.cos(y) - rightward * Math.sin(y),
                             eye[1] + forward * Math.sin(y) + rightward * Math.cos(y)], STEP_LIMIT);
      redraw();
    }

    // -- links: #scene=ID&at=X,Y&yaw=DEG&pitch=DEG&hfov=DEG&ui=0 -----------------------------
    function hashParams() {  // a malformed part (#scene=%) is no parameter, not a crash
      var params = Object.create(null);
      location.hash.replace(/^#/, "").split("&").forEach(function (part) {
        var m = /^([a-z]+)=(.*)$/.exec(part);
        if (!m) return;
        try { params[m[1]] = decodeURIComponent(m[2]); } catch (e) { /* ignored */ }
      });
      return params;
    }
    function sceneInHash() { var id = hashParams().scene; return id === undefined ? null : id; }
    function number(text) {
      var x = Number(text);
      return text !== undefined && text !== "" && isFinite(x) ? x : null;
    }

    /* The view a link asks for: its direction, and the eye at world position `at` (in the
     * scene's frame, relative to its viewpoint). */
    function followHash() {
      var p = hashParams(), id = p.scene !== undefined && scenes[p.scene] ? p.scene : world.start;
      var yaw = number(p.yaw), pitch = number(p.pitch), hfov = number(p.hfov);
      setView(yaw !== null ? yaw : view.yaw, pitch !== null ? pitch : view.pitch,
              hfov !== null ? hfov : view.hfov);
      container.classList.toggle("unroll-no-ui", p.ui === "0");
      var at = (p.at || "").split(",").map(number), pos = scenes[id].position;
      var offset = at.length === 2 && at[0] !== null && at[1] !== null ?
        [at[0] - pos[0], at[1] - pos[1]] : null;
      if (id !== place.scene || offset) show(id, offset);
    }

    /* What the tests read; they wait on it rather than sleep. `loading`: scripts and
     * decodes under way; `settled`: none, no frame asked for, no walk. */
    function state() {
      var busy = loader.busy();
      return {scene: place.scene, yaw: view.yaw, pitch: view.pitch, hfov: view.hfov,
              eye: place.eye.slice(), walking: !!place.walk, maxTexture: renderer.maxTexture,
              webgl: renderer.webgl, depth: !!loader.grid(place.scene), frames: stats.frames,
              neighbours: renderer.neighboursDrawn || 0,
              walkFrames: stats.walkFrames, drawn: stats.drawn, xr: xr.state(), loading: busy,
              settled: !busy && !pending && !place.walk};
    }

    function start() {
      window.addEventListener("resize", redraw);
      window.addEventListener("hashchange", function () {
        if (sceneInHash() !== null) followHash();
      });
      xr.offer();
      followHash();
    }

    return facade;
  }

  Unroll.Viewer = Viewer;

  // The page's viewer, when the page is a tour (index.html holds the world's JSON).
  var data = document.getElementById("unroll-world");
  if (data) {
    window.UnrollViewer = Viewer(document.body, JSON.parse(data.textContent));
    window.UnrollViewer.start();
  }
})(window.Unroll = window.Unroll || {});
