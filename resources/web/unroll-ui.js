/* Unroll web viewer, the page (Unroll.ui): the panel (titles, prompt, scene list), the
 * hotspots as focusable buttons on the floor, the minimap, the status line, the VR and
 * full-screen buttons, and the input: drag/touch/pinch/wheel to look and zoom, keys to
 * turn, step and zoom. Every text from the world (titles, prompts) is set with textContent,
 * never parsed as HTML; where it is composed with ours it is bidi-isolated.
 */
(function (Unroll) {
  "use strict";
  var G = Unroll.geometry;
  var DEG = Math.PI / 180;
  var STEP = 0.02;  // one key press moves the eye this far inside a scene (world units)

  /* The page's parts, inside `root`: index.html's markup, found in this one place. */
  function parts(root) {
    function part(id) { return root.querySelector("#unroll-" + id); }
    return {canvas: part("canvas"), hotspots: part("hotspots"), worldTitle: part("world-title"),
            sceneTitle: part("scene-title"), prompt: part("prompt"), list: part("list"),
            fullscreen: part("fullscreen"), vr: part("vr"), minimap: part("minimap"),
            status: part("status")};
  }

  /* World text composed with other text (the page title, labels, messages) is isolated,
   * so a title's own direction (an RTL override, say) cannot spill into ours. */
  function isolate(text) { return "\u2068" + text + "\u2069"; }

  /* `view` is the viewer's (read here, changed through `actions`: show(id), walkTo(link),
   * setView(yaw, pitch, hfov), step(forward, rightward), toggleVR()). */
  function create(page, world, view, actions) {
    var scenes = Object.create(null), order = [];
    world.scenes.forEach(function (s) { scenes[s.id] = s; order.push(s.id); });
    var canvas = page.canvas, buttons = [];

    function say(text) { page.status.textContent = text; }

    // -- hotspots: focusable buttons at the floor point where each neighbour stands ---------
    function linksFrom(id) { return world.links.filter(function (l) { return l.from === id; }); }

    /* Where a link's neighbour stands on the floor, in the current scene's frame. */
    function floorPoint(l) {
      var a = l.yaw * DEG;
      return [l.distance * Math.cos(a), l.distance * Math.sin(a), -world.camera_height];
    }

    function makeHotspots(current) {
      page.hotspots.textContent = "";
      buttons = linksFrom(current).filter(function (l) { return scenes[l.to]; }).map(function (l) {
        var btn = document.createElement("button");
        btn.className = "unroll-hotspot";
        btn.type = "button";
        btn.dataset.scene = l.to;
        btn.setAttribute("aria-label", "Go to " + isolate(scenes[l.to].title));
        btn.title = scenes[l.to].title;
        var label = document.createElement("span");
        label.textContent = scenes[l.to].title;
        btn.appendChild(label);
        btn.addEventListener("click", function (e) { e.stopPropagation(); actions.walkTo(l); });
        btn.style.display = "none";  // until the first frame places it
        page.hotspots.appendChild(btn);
        return {el: btn, link: l, at: floorPoint(l)};
      });
    }

    /* Each button where its floor point is on screen (basis `b`, frustum `f`); none while
     * walking, or behind the eye. */
    function placeHotspots(place, b, f) {
      var w = canvas.clientWidth, h = canvas.clientHeight, eye = place.eye;
      buttons.forEach(function (hs) {
        var d = [hs.at[0] - eye[0], hs.at[1] - eye[1], hs.at[2]];
        var z = d[0] * b.fwd[0] + d[1] * b.fwd[1] + d[2] * b.fwd[2];
        if (place.walk || z < 0.05 * Math.hypot(d[0], d[1], d[2])) { hs.el.style.display = "none"; return; }
        var x = (d[0] * b.right[0] + d[1] * b.right[1] + d[2] * b.right[2]) / z / f.tanX;
        var u = (d[0] * b.up[0] + d[1] * b.up[1] + d[2] * b.up[2]) / z / f.tanY;
        hs.el.style.display = "";
        hs.el.style.left = ((x + 1) / 2 * w) + "px";
        hs.el.style.top = ((1 - u) / 2 * h) + "px";
      });
    }

    // -- scene list and minimap ---------------------------------------------------------------
    function buildList() {
      var ids = [world.start].concat(order.filter(function (i) { return i !== world.start; }));
      ids.forEach(function (id) {
        var b = document.createElement("button");
        b.type = "button";
        b.dataset.scene = id;
        b.textContent = scenes[id].title;
        b.addEventListener("click", function () { actions.show(id); });
        var li = document.createElement("li");
        li.appendChild(b);
        page.list.appendChild(li);
      });
    }

    var mini = page.minimap, miniPos = null;
    function cellOf(s) {
      if (s.cell) return s.cell;
      return [s.position[1] / world.grid_step, -s.position[0] / world.grid_step];
    }
    function drawMinimap(current) {
      var ctx = mini.getContext("2d"), cells = world.scenes.map(cellOf);
      var xs = cells.map(function (c) { return c[0]; }), ys = cells.map(function (c) { return c[1]; });
      var x0 = Math.min.apply(null, xs), x1 = Math.max.apply(null, xs);
      var y0 = Math.min.apply(null, ys), y1 = Math.max.apply(null, ys);
      var size = Math.max(x1 - x0, y1 - y0, 1) + 1, W = mini.width, k = (W - 16) / size;
      function pos(c) { return [8 + (c[0] - x0 + 0.5) * k, 8 + (c[1] - y0 + 0.5) * k]; }
      ctx.clearRect(0, 0, W, mini.height);
      ctx.strokeStyle = "rgba(255,255,255,0.45)"; ctx.lineWidth = 2;
      world.links.forEach(function (l) {
        if (!scenes[l.from] || !scenes[l.to]) return;
        var a = pos(cellOf(scenes[l.from])), b = pos(cellOf(scenes[l.to]));
        ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
      });
      world.scenes.forEach(function (s) {
        var p = pos(cellOf(s));
        ctx.fillStyle = s.id === current ? "#409cff" : (s.id === world.start ? "#ffbe28" : "#ddd");
        ctx.beginPath(); ctx.arc(p[0], p[1], Math.max(3, Math.min(8, k / 4)), 0, 2 * Math.PI); ctx.fill();
      });
      miniPos = pos;
    }
    mini.addEventListener("click", function (e) {
      if (!miniPos) return;
      var r = mini.getBoundingClientRect(), best = null, bd = 1e9;
      world.scenes.forEach(function (s) {
        var p = miniPos(cellOf(s)), dx = p[0] - (e.clientX - r.left) * mini.width / r.width,
          dy = p[1] - (e.clientY - r.top) * mini.height / r.height, d = dx * dx + dy * dy;
        if (d < bd) { bd = d; best = s.id; }
      });
      if (best) actions.show(best);
    });

    /* The panel, the page's title, the list's current item, the hotspots and the minimap,
     * for scene `id` now on screen. */
    function showScene(id) {
      var scene = scenes[id];
      page.sceneTitle.textContent = scene.title;
      page.prompt.textContent = scene.prompt || "";
      document.title = isolate(scene.title) + " — " + isolate(world.title);
      Array.prototype.forEach.call(page.list.querySelectorAll("button"), function (b) {
        b.setAttribute("aria-current", b.dataset.scene === id ? "true" : "false");
      });
      makeHotspots(id);
      drawMinimap(id);
    }

    // -- input -------------------------------------------------------------------------------
    var pointers = {}, drag = null;
    canvas.addEventListener("pointerdown", function (e) {
      canvas.setPointerCapture(e.pointerId);
      pointers[e.pointerId] = [e.clientX, e.clientY];
      var ids = Object.keys(pointers);
      if (ids.length === 1) drag = {x: e.clientX, y: e.clientY, yaw: view.yaw, pitch: view.pitch};
      if (ids.length === 2) {
        var a = pointers[ids[0]], b = pointers[ids[1]];
        drag = {pinch: Math.hypot(a[0] - b[0], a[1] - b[1]), hfov: view.hfov};
      }
    });
    canvas.addEventListener("pointermove", function (e) {
      if (!pointers[e.pointerId] || !drag) return;
      pointers[e.pointerId] = [e.clientX, e.clientY];
      var ids = Object.keys(pointers);
      if (drag.pinch && ids.length === 2) {
        var a = pointers[ids[0]], b = pointers[ids[1]];
        actions.setView(view.yaw, view.pitch,
                        drag.hfov * drag.pinch / Math.max(Math.hypot(a[0] - b[0], a[1] - b[1]), 1));
      } else if (!drag.pinch) {
        var deg = view.hfov / Math.max(canvas.clientWidth, 1);
        actions.setView(drag.yaw - (e.clientX - drag.x) * deg, drag.pitch + (e.clientY - drag.y) * deg);
      }
    });
    function up(e) { delete pointers[e.pointerId]; if (!Object.keys(pointers).length) drag = null; }
    canvas.addEventListener("pointerup", up);
    canvas.addEventListener("pointercancel", up);
    canvas.addEventListener("wheel", function (e) {
      e.preventDefault();
      actions.setView(view.yaw, view.pitch, view.hfov * Math.pow(1.0015, e.deltaY));
    }, {passive: false});

    // W A S D and Shift+arrows step; arrows turn; + and - zoom.
    var STEPS = {w: [1, 0], s: [-1, 0], a: [0, -1], d: [0, 1],
                 ArrowUp: [1, 0], ArrowDown: [-1, 0], ArrowLeft: [0, -1], ArrowRight: [0, 1]};
    document.addEventListener("keydown", function (e) {
      if (e.target && e.target.tagName === "BUTTON" && (e.key === "Enter" || e.key === " ")) return;
      var turn = view.hfov / 12, k = e.key.length === 1 ? e.key.toLowerCase() : e.key;
      var stepKey = STEPS[k] && (k.length === 1 ? !e.ctrlKey && !e.metaKey : e.shiftKey);
      if (stepKey) actions.step(STEPS[k][0] * STEP, STEPS[k][1] * STEP);
      else if (k === "ArrowLeft") actions.setView(view.yaw - turn, view.pitch);
      else if (k === "ArrowRight") actions.setView(view.yaw + turn, view.pitch);
      else if (k === "ArrowUp") actions.setView(view.yaw, view.pitch + turn);
      else if (k === "ArrowDown") actions.setView(view.yaw, view.pitch - turn);
      else if (k === "+" || k === "=") actions.setView(view.yaw, view.pitch, view.hfov / 1.15);
      else if (k === "-") actions.setView(view.yaw, view.pitch, view.hfov * 1.15);
      else if (k === "f") toggleFullscreen();
      else return;
      e.preventDefault();
    });
    function toggleFullscreen() {
      var root = document.documentElement;
      if (document.fullscreenElement) document.exitFullscreen();
      else if (root.requestFullscreen) root.requestFullscreen();
    }
    page.fullscreen.addEventListener("click", toggleFullscreen);
    page.vr.addEventListener("click", actions.toggleVR);

    page.worldTitle.textContent = world.title;
    buildList();

    return {
      say: say, showScene: showScene, placeHotspots: placeHotspots,
      hotspots: function () { return buttons; },
      unavailable: function (id) {
        say("The panorama of " + isolate(scenes[id].title) + " could not be loaded.");
      },
      vrOffered: function () { page.vr.hidden = false; },
      vrStarted: function () {
        page.vr.textContent = "Exit VR";
        page.hotspots.hidden = true;  // the page's hotspots are not where the headset looks
      },
      vrEnded: function () { page.vr.textContent = "Enter VR"; page.hotspots.hidden = false; },
      vrFailed: function (message) { say("VR could not start: " + isolate(message)); }
    };
  }

  Unroll.ui = {parts: parts, create: create};
})(window.Unroll = window.Unroll || {});
