/* Unroll web viewer: a small WebGL 360° tour player that draws each scene as a mesh
 * through its depth, walks through the meshes, steps inside a scene, and runs in VR.
 *
 * Works from file:// — panoramas and depth grids arrive as data: URIs inside <script>
 * files (scenes/ID-W.js call UnrollViewer.image, scenes/ID-depth.js UnrollViewer.depth),
 * since browsers refuse WebGL textures from file:// images. No network, no dependencies
 * (unroll-geometry.js is ours). Every text from the world (titles, prompts) is set with
 * textContent, never parsed as HTML.
 *
 * Conventions as in the editor: yaw 0 at the image centre, east positive; world x =
 * north, y = east, z = up; links carry the yaw and distance to the neighbour; the eye is
 * at z = 0, the floor at −camera_height. A scene is drawn as its surface (unroll-geometry:
 * its depth, cut at silhouettes as the editor cuts it, or the floor proxy without depth)
 * in front of a sky sphere centred on the eye; every fragment looks the panorama up in the
 * direction its surface point has from the scene's viewpoint, so from the viewpoint the
 * view is the panorama's own, and from elsewhere it has the parallax of the depth.
 * Walking: the eye moves along the link through the current scene's surface while the
 * destination's surface, seen from the same place, is blended in.
 * Without WebGL the plain panorama is drawn per pixel on a 2-D canvas (bilinear, full
 * resolution), walks cross-fading through the floor proxy.
 */
(function () {
  "use strict";
  var G = window.UnrollGeometry;
  var world = JSON.parse(document.getElementById("unroll-world").textContent);
  // Maps keyed by scene id have no prototype, so an id such as "__proto__" is just a key.
  function table() { return Object.create(null); }
  var scenes = table(), order = [];
  world.scenes.forEach(function (s) { scenes[s.id] = s; order.push(s.id); });
  var PI = Math.PI, DEG = PI / 180;
  var HEIGHT = world.camera_height || 0;
  var FIRST_PITCH = -15;     // the first view looks a little down, at the floor's hotspots
  var STEP = 0.02;           // one key press moves the eye this far inside a scene…
  // …up to this far from the viewpoint (world units), as is a link's `at`: farther, one
  // panorama's depth shows more stretched disocclusion than scene, and the neighbours
  // (a grid step, 0.35, away) see that place better.
  var STEP_LIMIT = 0.3;
  var PROXY_ROWS = 64;       // the floor proxy's grid (its error is far below a pixel)
  var NEAR = 0.01, FAR = 1e5, SKY = 1000;
  var XR_EYE = 1.6;          // metres from the floor to the eye in VR: sets the world's scale
  var HOTSPOT_RADIUS = 0.05; // world units, the hotspot discs drawn in VR and hit by pointing
  var RAY_LENGTH = 3;        // metres: a controller's ray in VR when it points at no hotspot

  var VS = [
    "attribute vec3 p;",
    "uniform mat4 mvp;",
    "uniform vec3 shift;",
    "uniform float scale;",
    "varying vec3 dir;",
    "void main() { dir = p; gl_Position = mvp * vec4(shift + scale * p, 1.0); }"].join("\n");
  // The direction from the scene's viewpoint to the surface point picks the texel.
  var FS = [
    "precision highp float;",
    "varying vec3 dir;",
    "uniform sampler2D pano;",
    "const float PI = 3.141592653589793;",
    "void main() {",
    "  float yaw = atan(dir.y, dir.x);",
    "  float pitch = atan(dir.z, length(dir.xy));",
    "  gl_FragColor = vec4(texture2D(pano, vec2(yaw / (2.0 * PI) + 0.5, 0.5 - pitch / PI)).rgb, 1.0);",
    "}"].join("\n");
  var MARKER_VS = [
    "attribute vec3 p;",
    "uniform mat4 mvp;",
    "uniform vec3 centre;",
    "uniform float radius;",
    "varying vec2 at;",
    "void main() { at = p.xy; gl_Position = mvp * vec4(centre + radius * vec3(p.xy, 0.0), 1.0); }"
  ].join("\n");
  var MARKER_FS = [
    "precision mediump float;",
    "varying vec2 at;",
    "uniform float lit;",
    "void main() {",
    "  float r = length(at);",
    "  if (r > 1.0) discard;",
    "  vec3 fill = mix(vec3(0.25, 0.61, 1.0), vec3(1.0, 0.75, 0.16), lit);",
    "  gl_FragColor = vec4(r > 0.75 ? vec3(1.0) : fill, 1.0);",
    "}"].join("\n");
  var RAY_VS = "attribute vec3 p; uniform mat4 mvp; void main() { gl_Position = mvp * vec4(p, 1.0); }";
  var RAY_FS = ["precision mediump float;", "uniform vec3 colour;",
                "void main() { gl_FragColor = vec4(colour, 1.0); }"].join("\n");

  var canvas = document.getElementById("unroll-canvas");
  var attributes = {preserveDrawingBuffer: true, xrCompatible: true};
  var gl = canvas.getContext("webgl", attributes) ||
           canvas.getContext("experimental-webgl", attributes);
  var ctx2d = gl ? null : canvas.getContext("2d");  // CPU fallback without WebGL
  var uintIndices = gl ? !!gl.getExtension("OES_element_index_uint") : false;
  var maxTexture = gl ? gl.getParameter(gl.MAX_TEXTURE_SIZE) : 2048;
  var view = {yaw: 0, pitch: FIRST_PITCH, hfov: 90};
  var eye = [0, 0];          // the eye's offset from the current scene's viewpoint
  var current = null, walking = null;
  var programs = {}, textures = table(), meshes = table(), shared = {};
  var stats = {frames: 0, walkFrames: 0, drawn: null};

  // -- WebGL programs and shared meshes ---------------------------------------------------
  function shader(type, src) {
    var s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  }

  function program(vs, fs, names) {
    var prog = gl.createProgram();
    gl.attachShader(prog, shader(gl.VERTEX_SHADER, vs));
    gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, fs));
    gl.linkProgram(prog);
    var uni = {};
    names.forEach(function (n) { uni[n] = gl.getUniformLocation(prog, n); });
    return {prog: prog, uni: uni, p: gl.getAttribLocation(prog, "p")};
  }

  function upload(mesh) {
    var vbo = gl.createBuffer(), ibo = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, vbo);
    gl.bufferData(gl.ARRAY_BUFFER, mesh.positions, gl.STATIC_DRAW);
    var wide = mesh.vertices > 65535;  // only with OES_element_index_uint (checked)
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ibo);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, wide ? mesh.indices : new Uint16Array(mesh.indices),
                  gl.STATIC_DRAW);
    return {vbo: vbo, ibo: ibo, count: mesh.indices.length,
            type: wide ? gl.UNSIGNED_INT : gl.UNSIGNED_SHORT};
  }

  function release(mesh) { gl.deleteBuffer(mesh.vbo); gl.deleteBuffer(mesh.ibo); }

  function setup() {
    if (!gl) return;  // drawn by draw2d instead
    programs.surface = program(VS, FS, ["mvp", "shift", "scale", "pano"]);
    programs.marker = program(MARKER_VS, MARKER_FS, ["mvp", "centre", "radius", "lit"]);
    programs.ray = program(RAY_VS, RAY_FS, ["mvp", "colour"]);
    shared.ray = gl.createBuffer();  // the controllers' rays, refilled every VR frame
    shared.sky = upload(G.sphereMesh(32));
    shared.proxy = upload(G.surfaceMesh(G.proxyGrid(PROXY_ROWS, HEIGHT)));
    shared.disc = upload({positions: new Float32Array([-1, -1, 0, 1, -1, 0, -1, 1, 0, 1, 1, 0]),
                          indices: new Uint32Array([0, 1, 2, 2, 1, 3]), vertices: 4});
    gl.disable(gl.CULL_FACE);  // the world frame is left-handed: both faces are seen
  }

  /* A lost context (a GPU reset, too many pages with WebGL) takes every GL object with
   * it: nothing is drawn, and `data-ready` is withdrawn, until it is restored; then the
   * programs, buffers, textures and meshes are made again from what we keep (the decoded
   * images and depth grids) and the view is redrawn. */
  var lost = false;
  function watchContext() {
    if (!gl) return;
    canvas.addEventListener("webglcontextlost", function (e) {
      e.preventDefault();  // without it the browser never offers the context back
      lost = true;
      delete document.body.dataset.ready;
      if (xr.session) xr.session.end();
    });
    canvas.addEventListener("webglcontextrestored", function () {
      programs = {}; textures = table(); meshes = table(); shared = {};
      uintIndices = !!gl.getExtension("OES_element_index_uint");  // extensions are per context
      setup();
      lost = false;
      draw();
    });
  }

  // -- images and depth: the largest level the device can hold as a texture ----------------
  var images = table(), imageWaiting = table();
  var depthUris = table(), grids = table(), depthWaiting = table();

  function level(scene) {
    var best = scene.levels[scene.levels.length - 1];
    scene.levels.forEach(function (l) { if (l.width <= maxTexture && l.width > best.width) best = l; });
    if (best.width > maxTexture) best = scene.levels[scene.levels.length - 1];
    return best;
  }

  /* A document image: while the page loads, it holds the load event until decoded. */
  function decodeImage(uri, done, failed) {
    var img = document.createElement("img");
    img.hidden = true;
    img.alt = "";
    img.onload = function () { img.remove(); done(img); };
    img.onerror = function () { img.remove(); failed(); };
    document.body.appendChild(img);
    img.src = uri;
  }

  function flush(waiting, id, value) {
    (waiting[id] || []).forEach(function (f) { f(value); });
    delete waiting[id];
  }

  // Whatever waits for a scene's image or depth hears `true`, or `false` when it failed.
  var decoding = table(), noDepth = table();

  window.UnrollViewer = {
    image: function (id, width, uri) {
      decoding[id] = true;
      decodeImage(uri, function (img) {
        delete decoding[id];
        if (images[id] && images[id].width >= img.width) return;
        images[id] = img;
        flush(imageWaiting, id, true);
      }, function () { delete decoding[id]; flush(imageWaiting, id, false); });
    },
    depth: function (id, uri) {
      depthUris[id] = uri;
      if (depthWaiting[id]) decodeDepth(id);
    }
  };

  /* A depth that cannot be had leaves the scene drawn through the floor proxy. */
  function depthFailed(id) { noDepth[id] = true; flush(depthWaiting, id, false); }

  function decodeDepth(id) {
    decodeImage(depthUris[id], function (img) {
      var c = document.createElement("canvas");
      c.width = img.width; c.height = img.height;
      var g = c.getContext("2d", {willReadFrequently: true});
      g.drawImage(img, 0, 0);
      grids[id] = G.depthGrid(g.getImageData(0, 0, c.width, c.height).data, c.width, c.height);
      flush(depthWaiting, id, true);
    }, function () { depthFailed(id); });
  }

  /* Scripts by URL: index.html has no static tag for any of them, so this registry is the
   * only loader and each file is fetched (and its image decoded) once. A script that fails
   * to load, or runs without delivering what it was loaded for (`arrived`), calls `failed`
   * and is forgotten, so a later attempt fetches it again. From file:// a missing file
   * fails at once; the timeout is for a server that never answers. */
  var scripts = table(), LOAD_TIMEOUT = 60000;  // ms
  function addScript(file, arrived, failed) {
    if (scripts[file]) { scripts[file].failed.push(failed); return; }
    var s = document.createElement("script"), entry = scripts[file] = {el: s, failed: [failed]};
    function fail() {
      if (scripts[file] !== entry) return;
      delete scripts[file];
      s.remove();
      entry.failed.forEach(function (f) { f(); });
    }
    var timer = setTimeout(fail, LOAD_TIMEOUT);
    s.onerror = function () { clearTimeout(timer); fail(); };
    s.onload = function () { clearTimeout(timer); if (!arrived()) fail(); };
    s.src = file;
    document.head.appendChild(s);
  }

  function loadImage(id, done) {
    if (images[id]) { done(true); return; }
    var first = !imageWaiting[id];
    (imageWaiting[id] = imageWaiting[id] || []).push(done);
    if (first) {
      addScript(level(scenes[id]).file, function () { return !!(images[id] || decoding[id]); },
                function () { flush(imageWaiting, id, false); });
    }
  }

  /* The depth grid, when the scene has one, it could be loaded and the mesh can be drawn. */
  function hasDepth(id) { return !!(gl && uintIndices && scenes[id].depth && !noDepth[id]); }

  function loadDepth(id, done) {
    if (!hasDepth(id) || grids[id]) { done(); return; }
    var first = !depthWaiting[id];
    (depthWaiting[id] = depthWaiting[id] || []).push(done);
    if (!first) return;
    if (depthUris[id]) decodeDepth(id);
    else addScript(scenes[id].depth.file, function () { return depthUris[id] !== undefined; },
                   function () { depthFailed(id); });
  }

  /* `done(true)` once the scene can be drawn (its depth loaded, or given up for the proxy),
   * `done(false)` when its panorama cannot be had. */
  function load(id, done) {
    loadImage(id, function (ok) {
      if (ok) loadDepth(id, function () { done(true); });
      else done(false);
    });
  }

  /* GPU resources of what is on screen only: the current scene and a walk's target. */
  function keepOnly(id) {
    var keep = table(); keep[current] = 1; if (walking) keep[walking.target] = 1; keep[id] = 1;
    Object.keys(textures).forEach(function (k) {
      if (!keep[k]) { gl.deleteTexture(textures[k]); delete textures[k]; }
    });
    Object.keys(meshes).forEach(function (k) {
      if (!keep[k]) { release(meshes[k]); delete meshes[k]; delete grids[k]; }
    });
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
    keepOnly(id);
    return t;
  }

  function meshOf(id) {
    if (!grids[id]) return shared.proxy;
    if (!meshes[id]) { meshes[id] = upload(G.surfaceMesh(grids[id])); keepOnly(id); }
    return meshes[id];
  }

  // -- drawing through WebGL ----------------------------------------------------------------
  function drawMesh(mesh, mvp, shift, scale) {
    var s = programs.surface;
    gl.uniformMatrix4fv(s.uni.mvp, false, mvp);
    gl.uniform3f(s.uni.shift, shift[0], shift[1], shift[2]);
    gl.uniform1f(s.uni.scale, scale);
    gl.bindBuffer(gl.ARRAY_BUFFER, mesh.vbo);
    gl.vertexAttribPointer(s.p, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, mesh.ibo);
    gl.drawElements(gl.TRIANGLES, mesh.count, mesh.type, 0);
  }

  /* One scene seen from `at` (its own frame): the sky at infinity behind its surface. */
  function drawSurfaces(id, mvp, at) {
    gl.depthRange(1, 1);  // the sky lies behind everything
    drawMesh(shared.sky, mvp, [at[0], at[1], 0], SKY);
    gl.depthRange(0, 1);
    drawMesh(meshOf(id), mvp, [0, 0, 0], 1);
  }

  /* Scene `id` from `at`, over what is drawn with weight `alpha`. A blended scene first
   * lays down its depth alone, so only its nearest surface is blended in, once. */
  function drawScene(id, camera, at, alpha) {
    var mvp = G.multiply(camera, G.translation(-at[0], -at[1], 0));
    gl.useProgram(programs.surface.prog);
    gl.enableVertexAttribArray(programs.surface.p);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, texture(id));
    gl.uniform1i(programs.surface.uni.pano, 0);
    gl.clear(gl.DEPTH_BUFFER_BIT);
    if (alpha < 1) {
      gl.colorMask(false, false, false, false);
      drawSurfaces(id, mvp, at);
      gl.colorMask(true, true, true, true);
      gl.enable(gl.BLEND);
      gl.blendColor(0, 0, 0, alpha);
      gl.blendFunc(gl.CONSTANT_ALPHA, gl.ONE_MINUS_CONSTANT_ALPHA);
    }
    drawSurfaces(id, mvp, at);
    gl.disable(gl.BLEND);
  }

  /* What is on screen, through `camera` (the current scene's frame, relative to the eye,
   * to clip space): the walk's two scenes, or the current one from the eye. */
  function drawWorld(camera) {
    gl.enable(gl.DEPTH_TEST);
    gl.depthFunc(gl.LEQUAL);
    gl.clearColor(0, 0, 0, 1);
    gl.clear(gl.COLOR_BUFFER_BIT);
    if (!walking) { drawScene(current, camera, eye, 1); return; }
    var w = walking;
    if (w.mix < 1) drawScene(current, camera, w.eyeA, 1);
    if (w.mix > 0) drawScene(w.target, camera, w.eyeB, w.mix < 1 ? w.mix : 1);
  }

  function fitCanvas() {
    var w = canvas.clientWidth, h = canvas.clientHeight, dpr = window.devicePixelRatio || 1;
    var W = Math.max(2, Math.round(w * dpr)), H = Math.max(2, Math.round(h * dpr));
    if (canvas.width !== W || canvas.height !== H) { canvas.width = W; canvas.height = H; }
  }

  function frustum() {
    var tanX = Math.tan(view.hfov * DEG / 2);
    return {tanX: tanX, tanY: tanX * canvas.clientHeight / Math.max(canvas.clientWidth, 1)};
  }

  function draw() {
    if (!current || !images[current] || xr.session || lost) return;
    fitCanvas();
    var b = G.basis(view.yaw, view.pitch), f = frustum();
    if (gl) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.viewport(0, 0, canvas.width, canvas.height);
      drawWorld(G.multiply(G.perspective(f.tanX, f.tanY, NEAR, FAR), G.rotation(b)));
    } else {
      draw2d(b, f);
    }
    placeHotspots(b, f);
    drawn();
  }

  /* What the last frame showed (the tests read it), and `data-ready` once a still view is
   * on screen. */
  function drawn() {
    stats.frames++;
    var w = walking;
    stats.drawn = w ? {scene: current, target: w.target, s: w.s, mix: w.mix,
                       eye: w.eyeA.slice()} : {scene: current, eye: eye.slice()};
    if (w && w.s > 0 && w.s < 1) stats.walkFrames++;
    if (!w) document.body.dataset.ready = "1";
  }

  // -- the CPU fallback: the plain panorama, bilinear, at full resolution --------------------
  var pixels = table();
  function pixelsOf(id) {
    if (pixels[id]) return pixels[id];
    var img = images[id], c = document.createElement("canvas");
    c.width = img.width; c.height = img.height;
    var g = c.getContext("2d", {willReadFrequently: true});
    g.drawImage(img, 0, 0);
    var kept = table();  // hold at most the scenes on screen
    [current, walking && walking.target].forEach(function (k) { if (k && pixels[k]) kept[k] = pixels[k]; });
    pixels = kept;
    return (pixels[id] = {data: g.getImageData(0, 0, c.width, c.height).data, w: c.width, h: c.height});
  }

  /* Where the ray from (cx, cy) along d meets the floor proxy, as a direction (yaw, pitch)
   * from the viewpoint, into out. */
  function hitProxy(d, cx, cy, out) {
    var b = cx * d[0] + cy * d[1], t = -b + Math.sqrt(Math.max(b * b - cx * cx - cy * cy + 1, 0));
    var px = cx + t * d[0], py = cy + t * d[1], pz = t * d[2];
    if (HEIGHT > 0 && d[2] < 0) {
      var tf = HEIGHT / -d[2], qx = cx + tf * d[0], qy = cy + tf * d[1];
      if (qx * qx + qy * qy + HEIGHT * HEIGHT <= 1) { px = qx; py = qy; pz = -HEIGHT; }
    }
    out[0] = Math.atan2(py, px); out[1] = Math.atan2(pz, Math.sqrt(px * px + py * py));
  }

  function draw2d(b, f) {
    var W = canvas.width, H = canvas.height;
    var A = pixelsOf(current), B = walking && walking.mix > 0 ? pixelsOf(walking.target) : null;
    var out = ctx2d.createImageData(W, H), o = out.data, d = [0, 0, 0], ang = [0, 0];
    var m = B ? walking.mix : 0, ea = walking ? walking.eyeA : [0, 0], eb = walking ? walking.eyeB : [0, 0];
    for (var y = 0; y < H; y++) {
      var vy = 1 - 2 * (y + 0.5) / H;
      for (var x = 0; x < W; x++) {
        var vx = 2 * (x + 0.5) / W - 1, k = 4 * (y * W + x);
        for (var c = 0; c < 3; c++) d[c] = b.fwd[c] + vx * f.tanX * b.right[c] + vy * f.tanY * b.up[c];
        if (walking) hitProxy(d, ea[0], ea[1], ang); else direction(d, ang);
        sample(A, ang, o, k, 1 - m, false);
        if (B) { hitProxy(d, eb[0], eb[1], ang); sample(B, ang, o, k, m, true); }
        o[k + 3] = 255;
      }
    }
    ctx2d.putImageData(out, 0, 0);
  }

  function direction(d, out) {
    out[0] = Math.atan2(d[1], d[0]); out[1] = Math.atan2(d[2], Math.sqrt(d[0] * d[0] + d[1] * d[1]));
  }

  /* Bilinear, wrapping round in longitude and clamped at the poles (as the editor's). */
  function sample(P, ang, o, k, weight, add) {
    var u = (ang[0] / (2 * PI) + 0.5) * P.w - 0.5, v = (0.5 - ang[1] / PI) * P.h - 0.5;
    v = Math.min(Math.max(v, 0), P.h - 1);
    var u0 = Math.floor(u), v0 = Math.floor(v), fu = u - u0, fv = v - v0;
    var x0 = ((u0 % P.w) + P.w) % P.w, x1 = (x0 + 1) % P.w, y1 = Math.min(v0 + 1, P.h - 1);
    var i00 = 4 * (v0 * P.w + x0), i01 = 4 * (v0 * P.w + x1);
    var i10 = 4 * (y1 * P.w + x0), i11 = 4 * (y1 * P.w + x1), D = P.data;
    for (var c = 0; c < 3; c++) {
      var top = D[i00 + c] + (D[i01 + c] - D[i00 + c]) * fu;
      var bottom = D[i10 + c] + (D[i11 + c] - D[i10 + c]) * fu;
      o[k + c] = (add ? o[k + c] : 0) + (top + (bottom - top) * fv) * weight;
    }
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

  /* Where a link's neighbour stands on the floor, in the current scene's frame. */
  function floorPoint(l) {
    var a = l.yaw * DEG;
    return [l.distance * Math.cos(a), l.distance * Math.sin(a), -(HEIGHT || 0.3)];
  }

  function makeHotspots() {
    layer.textContent = "";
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
      btn.addEventListener("click", function (e) { e.stopPropagation(); walkTo(l); });
      btn.style.display = "none";  // until the first frame places it
      layer.appendChild(btn);
      return {el: btn, link: l, at: floorPoint(l)};
    });
  }

  function placeHotspots(b, f) {
    var w = canvas.clientWidth, h = canvas.clientHeight;
    buttons.forEach(function (hs) {
      var d = [hs.at[0] - eye[0], hs.at[1] - eye[1], hs.at[2]];
      var z = d[0] * b.fwd[0] + d[1] * b.fwd[1] + d[2] * b.fwd[2];
      if (walking || z < 0.05 * Math.hypot(d[0], d[1], d[2])) { hs.el.style.display = "none"; return; }
      var x = (d[0] * b.right[0] + d[1] * b.right[1] + d[2] * b.right[2]) / z / f.tanX;
      var u = (d[0] * b.up[0] + d[1] * b.up[1] + d[2] * b.up[2]) / z / f.tanY;
      hs.el.style.display = "";
      hs.el.style.left = ((x + 1) / 2 * w) + "px";
      hs.el.style.top = ((1 - u) / 2 * h) + "px";
    });
  }

  // -- scenes ----------------------------------------------------------------------------
  /* World text composed with other text (the page title, labels, messages) is isolated,
   * so a title's own direction (an RTL override, say) cannot spill into ours. */
  function isolate(text) { return "\u2068" + text + "\u2069"; }

  function say(text) { document.getElementById("unroll-status").textContent = text; }

  /* Each navigation takes a ticket; a load that finishes after a newer one began is
   * dropped, so the last thing asked for is what is shown. */
  var navigation = 0;

  function stopWalk() {
    walking = null;
    delete document.body.dataset.walking;
  }

  /* What is said when a scene's panorama cannot be had: the view stays where it was (the
   * link back to it in the address, `data-ready` again once it is redrawn). */
  function unavailable(id) {
    say("The panorama of " + isolate(scenes[id].title) + " could not be loaded.");
    if (!current) return;
    if (sceneInHash() !== current) history.replaceState(null, "", "#scene=" + encodeURIComponent(current));
    draw();
  }

  /* Show scene `id`; `at` (optional) is the eye's offset from its viewpoint. Any walk
   * under way is given up: what was chosen last wins. */
  function show(id, at) {
    if (!scenes[id]) id = world.start;
    var scene = scenes[id], ticket = ++navigation;
    if (walking) stopWalk();
    delete document.body.dataset.ready;
    load(id, function (ok) {
      if (ticket !== navigation) return;
      if (!ok) { unavailable(id); return; }
      current = id;
      eye = at && gl ? clampStep(at, STEP_LIMIT) : [0, 0];
      say("");
      document.body.dataset.scene = id;
      document.getElementById("unroll-scene-title").textContent = scene.title;
      document.getElementById("unroll-prompt").textContent = scene.prompt || "";
      document.title = isolate(scene.title) + " — " + isolate(world.title);
      if (sceneInHash() !== id) history.replaceState(null, "", "#scene=" + encodeURIComponent(id));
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

  /* Walk along a link: through both depths the eye goes the link's whole length; through
   * a proxy (a unit sphere) it must stay inside it, as in the editor. */
  function walkTo(link) {
    if (walking) return;
    var ticket = ++navigation;
    load(link.to, function (ok) {
      if (ticket !== navigation) return;
      if (!ok) { unavailable(link.to); return; }
      var depths = hasDepth(current) && hasDepth(link.to);
      var dist = depths ? link.distance : Math.min(link.distance, 0.9), a = link.yaw * DEG;
      walking = {target: link.to, d: [dist * Math.cos(a), dist * Math.sin(a)], from: eye.slice(),
                 t0: performance.now(), s: 0, mix: 0, eyeA: eye.slice(), eyeB: [0, 0]};
      advanceWalk(walking.t0);
      document.body.dataset.walking = "true";
      var w = walking;
      (function step() {  // this walk's frames only: a new one runs its own
        if (walking !== w) return;
        advanceWalk(performance.now());
        draw();
        if (walking === w) requestAnimationFrame(step);
      })();
    });
  }

  /* The walk at time `now` (both the page's frames and a VR session's call it); at its end
   * the destination is shown from its viewpoint. */
  function advanceWalk(now) {
    var w = walking, t = Math.min((now - w.t0) / UnrollViewer.walkDuration, 1);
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

  // -- stepping inside a scene ---------------------------------------------------------------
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
    if (!gl || walking || !current) return;
    var y = view.yaw * DEG;
    eye = clampStep([eye[0] + forward * Math.cos(y) - rightward * Math.sin(y),
                     eye[1] + forward * Math.sin(y) + rightward * Math.cos(y)], STEP_LIMIT);
    redraw();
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

  // -- VR (WebXR): the scene per eye, through its mesh; point at a hotspot and select ---------
  var xr = {session: null, space: null, layer: null, yaw: 0, views: 0, frames: 0, lit: null,
            rays: [], drawnRays: 0};
  var vrButton = document.getElementById("unroll-vr");

  function offerVR() {
    if (!gl || !navigator.xr || !navigator.xr.isSessionSupported) return;
    navigator.xr.isSessionSupported("immersive-vr").then(function (ok) {
      vrButton.hidden = !ok;
    }, function () {});
  }

  function enterVR() {
    if (xr.session) { xr.session.end(); return; }
    var session;
    navigator.xr.requestSession("immersive-vr").then(function (s) {
      session = s;
      // Made XR-compatible at creation; asking again can wait for a device forever.
      var compatible = (gl.getContextAttributes() || {}).xrCompatible;
      return compatible || !gl.makeXRCompatible ? null : gl.makeXRCompatible();
    }).then(function () {
      xr.layer = new XRWebGLLayer(session, gl);
      session.updateRenderState({baseLayer: xr.layer, depthNear: NEAR, depthFar: FAR});
      return session.requestReferenceSpace("local");  // its origin: the eye at the start
    }).then(function (space) {
      xr.session = session; xr.space = space; xr.yaw = view.yaw;
      session.addEventListener("select", selectInVR);
      session.addEventListener("end", function () {
        xr.session = null; vrButton.textContent = "Enter VR"; layer.hidden = false; redraw();
      });
      vrButton.textContent = "Exit VR";
      layer.hidden = true;  // the page's hotspots are not where the headset looks
      session.requestAnimationFrame(frameInVR);
    }).catch(function (e) {
      if (session) session.end();
      say("VR could not start: " + isolate(e.message));
    });
  }

  function metres() { return XR_EYE / (HEIGHT || 0.3); }

  function frameInVR(now, frame) {
    var session = frame.session || xr.session;
    if (!xr.session) return;
    session.requestAnimationFrame(frameInVR);
    var pose = frame.getViewerPose(xr.space);
    if (!pose) return;
    if (walking) advanceWalk(now);
    pointRays(frame);
    gl.bindFramebuffer(gl.FRAMEBUFFER, xr.layer.framebuffer);
    gl.enable(gl.SCISSOR_TEST);  // each eye clears its own half only
    var toXR = G.toXR(metres(), xr.yaw);
    pose.views.forEach(function (v) {
      var vp = xr.layer.getViewport(v);
      gl.viewport(vp.x, vp.y, vp.width, vp.height);
      gl.scissor(vp.x, vp.y, vp.width, vp.height);
      var camera = G.multiply(v.projectionMatrix, G.multiply(v.transform.inverse.matrix, toXR));
      drawWorld(camera);
      if (!walking) drawMarkers(camera);
      drawRays(camera);
      xr.views++;
    });
    gl.disable(gl.SCISSOR_TEST);
    xr.frames++;
    if (current) stats.drawn = {scene: current, eye: eye.slice(), views: pose.views.length};
  }

  function drawMarkers(camera) {
    var m = programs.marker, mvp = G.multiply(camera, G.translation(-eye[0], -eye[1], 0));
    gl.useProgram(m.prog);
    gl.enableVertexAttribArray(m.p);
    gl.uniformMatrix4fv(m.uni.mvp, false, mvp);
    gl.uniform1f(m.uni.radius, HOTSPOT_RADIUS);
    gl.bindBuffer(gl.ARRAY_BUFFER, shared.disc.vbo);
    gl.vertexAttribPointer(m.p, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, shared.disc.ibo);
    buttons.forEach(function (hs) {
      gl.uniform3f(m.uni.centre, hs.at[0], hs.at[1], hs.at[2] + 0.002);  // just above the floor
      gl.uniform1f(m.uni.lit, hs.link === xr.lit ? 1 : 0);
      gl.drawElements(gl.TRIANGLES, shared.disc.count, shared.disc.type, 0);
    });
  }

  /* Each controller's ray as a line, drawn after the scene and the discs with the depth
   * test on (hidden only behind nearer surfaces): amber on the disc it ends at, else pale. */
  function drawRays(camera) {
    var r = programs.ray, n = 0;
    gl.useProgram(r.prog);
    gl.enableVertexAttribArray(r.p);
    gl.uniformMatrix4fv(r.uni.mvp, false, G.multiply(camera, G.translation(-eye[0], -eye[1], 0)));
    gl.bindBuffer(gl.ARRAY_BUFFER, shared.ray);
    gl.vertexAttribPointer(r.p, 3, gl.FLOAT, false, 0, 0);
    xr.rays.forEach(function (ray, i) {
      if (ray.mode === "gaze" || ray.mode === "screen") return;  // no line from the eye itself
      if (ray.link) gl.uniform3f(r.uni.colour, 1.0, 0.55, 0.1);
      else gl.uniform3f(r.uni.colour, 0.85, 0.95, 1.0);
      gl.drawArrays(gl.LINES, 2 * i, 2);
      n++;
    });
    xr.drawnRays += n;
  }

  /* The hotspot a controller's ray passes within HOTSPOT_RADIUS of, nearest first, and how
   * far along the ray it ends there (where it meets the disc's floor, or past its nearest
   * approach); the ray in the current scene's frame. */
  function hotspotOnRay(origin, dir) {
    var best = null;
    buttons.forEach(function (hs) {
      var q = [hs.at[0] - origin[0], hs.at[1] - origin[1], hs.at[2] - origin[2]];
      var t = q[0] * dir[0] + q[1] * dir[1] + q[2] * dir[2];
      var miss = Math.hypot(q[0] - t * dir[0], q[1] - t * dir[1], q[2] - t * dir[2]);
      if (t > 0 && miss < HOTSPOT_RADIUS && (!best || t < best.t)) {
        var end = dir[2] < 0 ? Math.min(q[2] / dir[2], t + HOTSPOT_RADIUS) : t;
        best = {link: hs.link, t: t, end: end};
      }
    });
    return best;
  }

  function rayOf(frame, source) {
    var pose = source && source.targetRaySpace && frame.getPose(source.targetRaySpace, xr.space);
    if (!pose) return null;
    var m = pose.transform.matrix, k = metres();
    var o = G.fromXR(k, xr.yaw, [m[12], m[13], m[14]]);
    var d = G.fromXR(1, xr.yaw, [-m[8], -m[9], -m[10]]);
    var n = Math.hypot(d[0], d[1], d[2]) || 1;
    return {origin: [o[0] + eye[0], o[1] + eye[1], o[2]], dir: [d[0] / n, d[1] / n, d[2] / n]};
  }

  /* This frame's rays (xr.rays, uploaded as lines for drawRays) and the hotspot lit: the
   * first one pointed at. No hotspot is hit while walking. */
  function pointRays(frame) {
    var ends = [];
    xr.rays = [];
    xr.lit = null;
    Array.prototype.forEach.call(xr.session.inputSources || [], function (source) {
      var ray = rayOf(frame, source);
      if (!ray) return;
      var hit = walking ? null : hotspotOnRay(ray.origin, ray.dir);
      var t = hit ? hit.end : RAY_LENGTH / metres(), o = ray.origin, d = ray.dir;
      xr.lit = xr.lit || (hit && hit.link);
      xr.rays.push({mode: source.targetRayMode, link: hit && hit.link});
      ends.push(o[0], o[1], o[2], o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]);
    });
    gl.bindBuffer(gl.ARRAY_BUFFER, shared.ray);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(ends), gl.DYNAMIC_DRAW);
  }

  function selectInVR(e) {
    var ray = rayOf(e.frame, e.inputSource), hit = ray && hotspotOnRay(ray.origin, ray.dir);
    if (hit) walkTo(hit.link);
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

  // W A S D and Shift+arrows step; arrows turn; + and - zoom.
  var STEPS = {w: [1, 0], s: [-1, 0], a: [0, -1], d: [0, 1],
               ArrowUp: [1, 0], ArrowDown: [-1, 0], ArrowLeft: [0, -1], ArrowRight: [0, 1]};
  document.addEventListener("keydown", function (e) {
    if (e.target && e.target.tagName === "BUTTON" && (e.key === "Enter" || e.key === " ")) return;
    var turn = view.hfov / 12, k = e.key.length === 1 ? e.key.toLowerCase() : e.key;
    var stepKey = STEPS[k] && (k.length === 1 ? !e.ctrlKey && !e.metaKey : e.shiftKey);
    if (stepKey) stepEye(STEPS[k][0] * STEP, STEPS[k][1] * STEP);
    else if (k === "ArrowLeft") setView(view.yaw - turn, view.pitch);
    else if (k === "ArrowRight") setView(view.yaw + turn, view.pitch);
    else if (k === "ArrowUp") setView(view.yaw, view.pitch + turn);
    else if (k === "ArrowDown") setView(view.yaw, view.pitch - turn);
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
  vrButton.addEventListener("click", enterVR);
  window.addEventListener("resize", redraw);

  // -- links: #scene=ID&at=X,Y&yaw=DEG&pitch=DEG&hfov=DEG&ui=0 -------------------------------
  function hashParams() {  // a malformed part (#scene=%) is no parameter, not a crash
    var params = table();
    location.hash.replace(/^#/, "").split("&").forEach(function (part) {
      var m = /^([a-z]+)=(.*)$/.exec(part);
      if (!m) return;
      try { params[m[1]] = decodeURIComponent(m[2]); } catch (e) { /* ignored */ }
    });
    return params;
  }
  function sceneInHash() { var id = hashParams().scene; return id === undefined ? null : id; }
  function number(text) { var x = Number(text); return text !== undefined && text !== "" && isFinite(x) ? x : null; }

  /* The view a link asks for: its direction, and the eye at world position `at` (in the
   * scene's frame, relative to its viewpoint). */
  function followHash() {
    var p = hashParams(), id = p.scene !== undefined && scenes[p.scene] ? p.scene : world.start;
    var yaw = number(p.yaw), pitch = number(p.pitch), hfov = number(p.hfov);
    setView(yaw !== null ? yaw : view.yaw, pitch !== null ? pitch : view.pitch,
            hfov !== null ? hfov : view.hfov);
    document.body.classList.toggle("unroll-no-ui", p.ui === "0");
    var at = (p.at || "").split(",").map(number), pos = scenes[id].position;
    var offset = at.length === 2 && at[0] !== null && at[1] !== null ?
      [at[0] - pos[0], at[1] - pos[1]] : null;
    if (id !== current || offset) show(id, offset);
  }
  window.addEventListener("hashchange", function () {
    if (sceneInHash() !== null) followHash();
  });

  window.UnrollViewer.state = function () {
    return {scene: current, yaw: view.yaw, pitch: view.pitch, hfov: view.hfov, eye: eye.slice(),
            walking: !!walking, maxTexture: maxTexture, webgl: !!gl, depth: !!grids[current],
            frames: stats.frames, walkFrames: stats.walkFrames, drawn: stats.drawn,
            xr: {active: !!xr.session, frames: xr.frames, views: xr.views, rays: xr.drawnRays,
                 pointing: xr.lit ? xr.lit.to : null}};
  };
  window.UnrollViewer.setView = setView;
  window.UnrollViewer.step = stepEye;
  window.UnrollViewer.walkDuration = 900;  // ms

  setup();
  watchContext();
  document.getElementById("unroll-world-title").textContent = world.title;
  buildList();
  offerVR();
  followHash();
})();
