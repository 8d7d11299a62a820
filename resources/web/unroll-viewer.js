/* Unroll web viewer: a small WebGL 360° tour player with parallax-correct walking.
 *
 * Works from file:// — panoramas arrive as data: URIs inside <script> files
 * (scenes/ID-W.js call UnrollViewer.image), since browsers refuse WebGL textures
 * from file:// images. No network, no dependencies. Every text from the world
 * (titles, prompts) is set with textContent, never parsed as HTML.
 *
 * Conventions as in the editor: yaw 0 at the image centre, east positive; world
 * x = north, y = east, z = up; links carry the yaw and distance to the neighbour.
 * Walking: the view rays leave s·D (D = displacement to the neighbour) and meet the
 * scene's proxy (unit sphere, optionally cut by a floor at -h), exactly as the warp
 * does, and cross-fade into the neighbour seen from (s-1)·D.
 */
(function () {
  "use strict";
  var world = JSON.parse(document.getElementById("unroll-world").textContent);
  // Maps keyed by scene id have no prototype, so an id such as "__proto__" is just a key.
  function table() { return Object.create(null); }
  var scenes = table(), order = [];
  world.scenes.forEach(function (s) { scenes[s.id] = s; order.push(s.id); });
  var images = table(), waiting = table();
  var PI = Math.PI, DEG = PI / 180;

  var VS = "attribute vec2 p; varying vec2 v; void main(){ v = p; gl_Position = vec4(p, 0.0, 1.0); }";
  var FS = [
    "precision highp float;",
    "varying vec2 v;",
    "uniform sampler2D texA, texB;",
    "uniform vec2 offA, offB;",
    "uniform float mixAB, floorH, tanX, tanY;",
    "uniform vec3 fwd, right, up;",
    "const float PI = 3.141592653589793;",
    "vec3 hit(vec3 d, vec2 c) {",
    "  float b = c.x * d.x + c.y * d.y;",
    "  float t = -b + sqrt(max(b * b - dot(c, c) + 1.0, 0.0));",
    "  vec3 p = vec3(c, 0.0) + t * d;",
    "  if (floorH > 0.0 && d.z < 0.0) {",
    "    float tf = floorH / -d.z;",
    "    vec2 q = c + tf * d.xy;",
    "    if (dot(q, q) + floorH * floorH <= 1.0) p = vec3(q, -floorH);",
    "  }",
    "  return p;",
    "}",
    "vec4 look(sampler2D tex, vec3 p) {",
    "  float yaw = atan(p.y, p.x);",
    "  float pitch = atan(p.z, length(p.xy));",
    "  return texture2D(tex, vec2(yaw / (2.0 * PI) + 0.5, 0.5 - pitch / PI));",
    "}",
    "void main() {",
    "  vec3 d = normalize(fwd + v.x * tanX * right + v.y * tanY * up);",
    "  vec4 a = look(texA, hit(d, offA));",
    "  if (mixAB > 0.0) { a = mix(a, look(texB, hit(d, offB)), mixAB); }",
    "  gl_FragColor = vec4(a.rgb, 1.0);",
    "}"].join("\n");

  var canvas = document.getElementById("unroll-canvas");
  var gl = canvas.getContext("webgl", {preserveDrawingBuffer: true}) ||
           canvas.getContext("experimental-webgl", {preserveDrawingBuffer: true});
  var ctx2d = gl ? null : canvas.getContext("2d");  // CPU fallback without WebGL
  var view = {yaw: 0, pitch: 0, hfov: 90};
  var current = null, walking = null, textures = table(), prog = null, uni = {};
  var maxTexture = gl ? gl.getParameter(gl.MAX_TEXTURE_SIZE) : 2048;

  function shader(type, src) {
    var s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  }

  function setup() {
    if (!gl) return;  // drawn by draw2d instead
    prog = gl.createProgram();
    gl.attachShader(prog, shader(gl.VERTEX_SHADER, VS));
    gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, FS));
    gl.linkProgram(prog);
    gl.useProgram(prog);
    var buf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
    var loc = gl.getAttribLocation(prog, "p");
    gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, 2, gl.FLOAT, false, 0, 0);
    ["texA", "texB", "offA", "offB", "mixAB", "floorH", "tanX", "tanY", "fwd", "right", "up"]
      .forEach(function (n) { uni[n] = gl.getUniformLocation(prog, n); });
    gl.uniform1i(uni.texA, 0);
    gl.uniform1i(uni.texB, 1);
  }

  // -- images: the largest level the device can hold as a texture -----------------------
  function level(scene) {
    var best = scene.levels[scene.levels.length - 1];
    scene.levels.forEach(function (l) { if (l.width <= maxTexture && l.width > best.width) best = l; });
    if (best.width > maxTexture) best = scene.levels[scene.levels.length - 1];
    return best;
  }

  window.UnrollViewer = {
    image: function (id, width, uri) {
      // A document image: while the page loads, it holds the load event until decoded.
      var img = document.createElement("img");
      img.hidden = true;
      img.alt = "";
      img.onload = function () {
        if (images[id] && images[id].width >= img.width) return;
        images[id] = img;
        (waiting[id] || []).forEach(function (f) { f(img); });
        delete waiting[id];
        img.remove();
      };
      document.body.appendChild(img);
      img.src = uri;
    }
  };

  function load(id, done) {
    if (images[id]) { done(images[id]); return; }
    var first = !waiting[id];
    (waiting[id] = waiting[id] || []).push(done);
    var file = level(scenes[id]).file;
    // Compared as text, not put into a selector: ids and file names are data.
    var present = Array.prototype.some.call(document.scripts, function (el) {
      return el.getAttribute("src") === file;
    });
    if (first && !present) {
      var s = document.createElement("script");
      s.src = file;
      document.head.appendChild(s);
    }
  }

  function texture(id) {
    if (textures[id]) return textures[id];
    var t = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, t);
    gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB, gl.RGB, gl.UNSIGNED_BYTE, images[id]);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    textures[id] = t;
    var keep = table(); keep[current] = 1; if (walking) keep[walking.target] = 1; keep[id] = 1;
    Object.keys(textures).forEach(function (k) {  // free what is not on screen
      if (!keep[k]) { gl.deleteTexture(textures[k]); delete textures[k]; }
    });
    return t;
  }

  // -- drawing ---------------------------------------------------------------------------
  function basis() {
    var y = view.yaw * DEG, p = view.pitch * DEG;
    return {
      fwd: [Math.cos(p) * Math.cos(y), Math.cos(p) * Math.sin(y), Math.sin(p)],
      right: [-Math.sin(y), Math.cos(y), 0],
      up: [-Math.sin(p) * Math.cos(y), -Math.sin(p) * Math.sin(y), Math.cos(p)]
    };
  }

  function draw() {
    if (!current || !images[current]) return;
    if (!gl) { draw2d(); return; }
    var w = canvas.clientWidth, h = canvas.clientHeight, dpr = window.devicePixelRatio || 1;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
    }
    gl.viewport(0, 0, canvas.width, canvas.height);
    var b = basis(), tanX = Math.tan(view.hfov * DEG / 2), tanY = tanX * h / Math.max(w, 1);
    gl.uniform3fv(uni.fwd, b.fwd); gl.uniform3fv(uni.right, b.right); gl.uniform3fv(uni.up, b.up);
    gl.uniform1f(uni.tanX, tanX); gl.uniform1f(uni.tanY, tanY);
    gl.uniform1f(uni.floorH, world.camera_height || 0);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, texture(current));
    if (walking) {
      var s = walking.s, D = walking.d;
      gl.uniform2f(uni.offA, s * D[0], s * D[1]);
      gl.uniform2f(uni.offB, (s - 1) * D[0], (s - 1) * D[1]);
      gl.uniform1f(uni.mixAB, walking.mix);
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D, texture(walking.target));
    } else {
      gl.uniform2f(uni.offA, 0, 0); gl.uniform2f(uni.offB, 0, 0); gl.uniform1f(uni.mixAB, 0);
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D, texture(current));
    }
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    placeHotspots(b, tanX, tanY, w, h);
  }

  // -- the CPU fallback: the same geometry, per pixel, at a reduced resolution ------------
  var pixels = table();
  function pixelsOf(id) {
    if (pixels[id]) return pixels[id];
    var img = images[id], c = document.createElement("canvas");
    c.width = img.width; c.height = img.height;
    var g = c.getContext("2d");
    g.drawImage(img, 0, 0);
    var kept = table();  // hold at most the scenes on screen
    [current, walking && walking.target].forEach(function (k) { if (k && pixels[k]) kept[k] = pixels[k]; });
    pixels = kept;
    return (pixels[id] = {data: g.getImageData(0, 0, c.width, c.height).data, w: c.width, h: c.height});
  }
  function hitJS(d, cx, cy, out) {
    var b = cx * d[0] + cy * d[1], t = -b + Math.sqrt(Math.max(b * b - cx * cx - cy * cy + 1, 0));
    var px = cx + t * d[0], py = cy + t * d[1], pz = t * d[2], h = world.camera_height || 0;
    if (h > 0 && d[2] < 0) {
      var tf = h / -d[2], qx = cx + tf * d[0], qy = cy + tf * d[1];
      if (qx * qx + qy * qy + h * h <= 1) { px = qx; py = qy; pz = -h; }
    }
    out[0] = Math.atan2(py, px); out[1] = Math.atan2(pz, Math.sqrt(px * px + py * py));
  }
  function draw2d() {
    var w = canvas.clientWidth, h = canvas.clientHeight, scale = 0.5;
    var W = Math.max(2, Math.round(w * scale)), H = Math.max(2, Math.round(h * scale));
    if (canvas.width !== W || canvas.height !== H) { canvas.width = W; canvas.height = H; }
    var b = basis(), tanX = Math.tan(view.hfov * DEG / 2), tanY = tanX * h / Math.max(w, 1);
    var A = pixelsOf(current), B = walking ? pixelsOf(walking.target) : null;
    var out = ctx2d.createImageData(W, H), o = out.data, d = [0, 0, 0], ang = [0, 0];
    var s = walking ? walking.s : 0, m = walking ? walking.mix : 0, D = walking ? walking.d : [0, 0];
    for (var y = 0; y < H; y++) {
      var vy = 1 - 2 * (y + 0.5) / H;
      for (var x = 0; x < W; x++) {
        var vx = 2 * (x + 0.5) / W - 1;
        d[0] = b.fwd[0] + vx * tanX * b.right[0] + vy * tanY * b.up[0];
        d[1] = b.fwd[1] + vx * tanX * b.right[1] + vy * tanY * b.up[1];
        d[2] = b.fwd[2] + vx * tanX * b.right[2] + vy * tanY * b.up[2];
        var n = Math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        d[0] /= n; d[1] /= n; d[2] /= n;
        var k = 4 * (y * W + x);
        hitJS(d, s * D[0], s * D[1], ang);
        sample(A, ang, o, k, 1 - m, false);
        if (B && m > 0) { hitJS(d, (s - 1) * D[0], (s - 1) * D[1], ang); sample(B, ang, o, k, m, true); }
        o[k + 3] = 255;
      }
    }
    ctx2d.putImageData(out, 0, 0);
    placeHotspots(b, tanX, tanY, w, h);
  }
  function sample(P, ang, o, k, weight, add) {
    var u = Math.floor((ang[0] / (2 * PI) + 0.5) * P.w) % P.w, v = Math.floor((0.5 - ang[1] / PI) * P.h);
    if (u < 0) u += P.w;
    v = Math.min(Math.max(v, 0), P.h - 1);
    var i = 4 * (v * P.w + u);
    for (var c = 0; c < 3; c++) o[k + c] = (add ? o[k + c] : 0) + P.data[i + c] * weight;
  }

  var pending = false;
  function redraw() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(function () { pending = false; draw(); });
  }

  // -- hotspots: focusable buttons at the floor point where each neighbour stands --------
  var layer = document.getElementById("unroll-hotspots");
  var buttons = [];

  function linksFrom(id) { return world.links.filter(function (l) { return l.from === id; }); }

  function makeHotspots() {
    layer.textContent = "";
    buttons = linksFrom(current).filter(function (l) { return scenes[l.to]; }).map(function (l) {
      var btn = document.createElement("button");
      btn.className = "unroll-hotspot";
      btn.type = "button";
      btn.dataset.scene = l.to;
      btn.setAttribute("aria-label", "Go to " + scenes[l.to].title);
      btn.title = scenes[l.to].title;
      var label = document.createElement("span");
      label.textContent = scenes[l.to].title;
      btn.appendChild(label);
      btn.addEventListener("click", function (e) { e.stopPropagation(); walkTo(l); });
      btn.style.display = "none";  // until the first frame places it
      layer.appendChild(btn);
      var pitch = -Math.atan2(world.camera_height || 0.3, Math.max(l.distance, 1e-3)) / DEG;
      return {el: btn, yaw: l.yaw, pitch: pitch};
    });
  }

  function placeHotspots(b, tanX, tanY, w, h) {
    buttons.forEach(function (hs) {
      var y = hs.yaw * DEG, p = hs.pitch * DEG;
      var d = [Math.cos(p) * Math.cos(y), Math.cos(p) * Math.sin(y), Math.sin(p)];
      var z = d[0] * b.fwd[0] + d[1] * b.fwd[1] + d[2] * b.fwd[2];
      if (walking || z < 0.05) { hs.el.style.display = "none"; return; }
      var x = (d[0] * b.right[0] + d[1] * b.right[1] + d[2] * b.right[2]) / z / tanX;
      var u = (d[0] * b.up[0] + d[1] * b.up[1] + d[2] * b.up[2]) / z / tanY;
      hs.el.style.display = "";
      hs.el.style.left = ((x + 1) / 2 * w) + "px";
      hs.el.style.top = ((1 - u) / 2 * h) + "px";
    });
  }

  // -- scenes ----------------------------------------------------------------------------
  function show(id, keepView) {
    if (!scenes[id]) id = world.start;
    var scene = scenes[id];
    load(id, function () {
      current = id;
      document.body.dataset.scene = id;
      document.getElementById("unroll-scene-title").textContent = scene.title;
      document.getElementById("unroll-prompt").textContent = scene.prompt || "";
      document.title = scene.title + " — " + world.title;
      if (location.hash !== "#scene=" + encodeURIComponent(id)) {
        history.replaceState(null, "", "#scene=" + encodeURIComponent(id));
      }
      Array.prototype.forEach.call(document.querySelectorAll("#unroll-list button"), function (b) {
        b.setAttribute("aria-current", b.dataset.scene === id ? "true" : "false");
      });
      makeHotspots();
      drawMinimap();
      draw();  // at once: the first frame is there by the time the page has loaded
      linksFrom(id).forEach(function (l) { if (scenes[l.to]) load(l.to, function () {}); });
    });
  }

  function smooth(t) { t = Math.min(Math.max(t, 0), 1); return t * t * (3 - 2 * t); }

  function walkTo(link) {
    if (walking) return;
    load(link.to, function () {
      var dist = Math.min(link.distance, 0.9), a = link.yaw * DEG;
      walking = {target: link.to, d: [dist * Math.cos(a), dist * Math.sin(a)], s: 0, mix: 0};
      document.body.dataset.walking = "true";
      var t0 = performance.now(), dur = 900;
      (function step(now) {
        var t = Math.min((now - t0) / dur, 1);
        walking.s = smooth(t);
        walking.mix = smooth((t - 0.25) / 0.6);
        draw();
        if (t < 1) { requestAnimationFrame(step); return; }
        walking = null;
        delete document.body.dataset.walking;
        show(link.to, true);
      })(t0);
    });
  }

  // -- scene list and minimap --------------------------------------------------------------
  function buildList() {
    var list = document.getElementById("unroll-list");
    var ids = [world.start].concat(order.filter(function (i) { return i !== world.start; }));
    ids.forEach(function (id) {
      var b = document.createElement("button");
      b.type = "button";
      b.dataset.scene = id;
      b.textContent = scenes[id].title;
      b.addEventListener("click", function () { show(id); });
      var li = document.createElement("li");
      li.appendChild(b);
      list.appendChild(li);
    });
  }

  var mini = document.getElementById("unroll-minimap");
  function cellOf(s) {
    if (s.cell) return s.cell;
    var step = world.grid_step || 0.35;
    return [s.position[1] / step, -s.position[0] / step];
  }
  function drawMinimap() {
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
      ctx.beginPath(); ctx.arc(p[0], p[1], Math.max(3, Math.min(8, k / 4)), 0, 2 * PI); ctx.fill();
    });
    mini._pos = pos; mini._cell = cellOf;
  }
  mini.addEventListener("click", function (e) {
    var r = mini.getBoundingClientRect(), best = null, bd = 1e9;
    world.scenes.forEach(function (s) {
      var p = mini._pos(mini._cell(s)), dx = p[0] - (e.clientX - r.left) * mini.width / r.width,
        dy = p[1] - (e.clientY - r.top) * mini.height / r.height, d = dx * dx + dy * dy;
      if (d < bd) { bd = d; best = s.id; }
    });
    if (best) show(best);
  });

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
      setView(view.yaw, view.pitch, drag.hfov * drag.pinch / Math.max(Math.hypot(a[0] - b[0], a[1] - b[1]), 1));
    } else if (!drag.pinch) {
      var deg = view.hfov / Math.max(canvas.clientWidth, 1);
      setView(drag.yaw - (e.clientX - drag.x) * deg, drag.pitch + (e.clientY - drag.y) * deg);
    }
  });
  function up(e) { delete pointers[e.pointerId]; if (!Object.keys(pointers).length) drag = null; }
  canvas.addEventListener("pointerup", up);
  canvas.addEventListener("pointercancel", up);
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault();
    setView(view.yaw, view.pitch, view.hfov * Math.pow(1.0015, e.deltaY));
  }, {passive: false});
  document.addEventListener("keydown", function (e) {
    if (e.target && e.target.tagName === "BUTTON" && (e.key === "Enter" || e.key === " ")) return;
    var step = view.hfov / 12, k = e.key;
    if (k === "ArrowLeft") setView(view.yaw - step, view.pitch);
    else if (k === "ArrowRight") setView(view.yaw + step, view.pitch);
    else if (k === "ArrowUp") setView(view.yaw, view.pitch + step);
    else if (k === "ArrowDown") setView(view.yaw, view.pitch - step);
    else if (k === "+" || k === "=") setView(view.yaw, view.pitch, view.hfov / 1.15);
    else if (k === "-") setView(view.yaw, view.pitch, view.hfov * 1.15);
    else if (k === "f") toggleFullscreen();
    else return;
    e.preventDefault();
  });
  function setView(yaw, pitch, hfov) {
    view.yaw = ((yaw + 180) % 360 + 360) % 360 - 180;
    view.pitch = Math.max(-89.9, Math.min(89.9, pitch));
    if (hfov !== undefined) view.hfov = Math.max(20, Math.min(130, hfov));
    redraw();
  }
  function toggleFullscreen() {
    var root = document.documentElement;
    if (document.fullscreenElement) document.exitFullscreen();
    else if (root.requestFullscreen) root.requestFullscreen();
  }
  document.getElementById("unroll-fullscreen").addEventListener("click", toggleFullscreen);
  window.addEventListener("resize", redraw);
  function sceneInHash() {  // a malformed deep link (#scene=%) is no link, not a crash
    var m = /scene=([^&]+)/.exec(location.hash);
    try { return m ? decodeURIComponent(m[1]) : null; } catch (e) { return null; }
  }
  window.addEventListener("hashchange", function () {
    var id = sceneInHash();
    if (id !== null && id !== current) show(id);
  });

  window.UnrollViewer.state = function () {
    return {scene: current, yaw: view.yaw, pitch: view.pitch, hfov: view.hfov,
            walking: !!walking, maxTexture: maxTexture};
  };
  window.UnrollViewer.setView = setView;

  setup();
  document.getElementById("unroll-world-title").textContent = world.title;
  buildList();
  var linked = sceneInHash();
  show(linked !== null ? linked : world.start);
})();
