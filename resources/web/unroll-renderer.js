/* Unroll web viewer, renderer (Unroll.renderer): the scenes through WebGL 1.
 *
 * A scene is drawn as its surface (unroll-geometry: its depth, cut at silhouettes as the
 * editor cuts it, or the floor proxy without depth) in front of a sky sphere centred on
 * the eye; every fragment looks the panorama up in the direction its surface point has
 * from the scene's viewpoint, so from the viewpoint the view is the panorama's own, and
 * from elsewhere it has the parallax of the depth. During a walk the destination's
 * surface, seen from the same place, is blended in. For VR it also draws the hotspots'
 * discs and the controllers' rays, per eye.
 *
 * What is drawn is a `place`: {scene, eye, walk} (the viewer's), the walk {target, mix,
 * eyeA, eyeB}. Images and depth grids come from `source` (the loader); on the GPU are only
 * those of the scenes on screen.
 */
(function (Unroll) {
  "use strict";
  var G = Unroll.geometry;
  var PROXY_ROWS = 64;  // the floor proxy's grid (its error is far below a pixel)
  var NEAR = 0.01, FAR = 1e5, SKY = 1000;
  // Linked scenes drawn with the current one (stepping, walking), and how far behind its
  // own surface theirs are pushed: the window depth range starting at 0.03 moves a surface
  // at distance d back by about 3 % of d (carried depth disagrees by less).
  var NEIGHBOURS = 4, NEIGHBOUR_BEHIND = 0.03;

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
  var RAY_LIT = [1.0, 0.55, 0.1], RAY_UNLIT = [0.85, 0.95, 1.0];  // amber on a hotspot, else pale

  function table() { return Object.create(null); }

  /* A renderer on `canvas`, or null when the browser gives no WebGL or a shader of ours
   * does not compile or link there (the viewer then draws in 2-D: unroll-flat). `events`:
   * lost() and restored(), the context going and coming back. */
  function create(canvas, world, events) {
    // The stencil marks where a surface is drawn, so stand-ins fill only what none shows.
    var attributes = {preserveDrawingBuffer: true, xrCompatible: true, stencil: true};
    var gl = canvas.getContext("webgl", attributes) ||
             canvas.getContext("experimental-webgl", attributes);
    if (!gl) return null;
    var programs = {}, shared = {}, textures = table(), meshes = table();
    var positions = table(), inXR = false;
    world.scenes.forEach(function (s) { if (s.position) positions[s.id] = s.position; });
    var r = {webgl: true, canvas: canvas, gl: gl, near: NEAR, far: FAR, lost: false,
             source: null, maxTexture: gl.getParameter(gl.MAX_TEXTURE_SIZE), meshes: false};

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
      if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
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
      var count = mesh.indices.length;
      return {vbo: vbo, ibo: ibo, count: count,
              surface: mesh.surface === undefined ? count : mesh.surface,
              type: wide ? gl.UNSIGNED_INT : gl.UNSIGNED_SHORT, size: wide ? 4 : 2};
    }

    function release(mesh) { gl.deleteBuffer(mesh.vbo); gl.deleteBuffer(mesh.ibo); }

    /* Everything on the GPU that is not a scene's: made at the start and after a restore. */
    function setup() {
      r.meshes = !!gl.getExtension("OES_element_index_uint");  // extensions are per context
      programs.surface = program(VS, FS, ["mvp", "shift", "scale", "pano"]);
      programs.marker = program(MARKER_VS, MARKER_FS, ["mvp", "centre", "radius", "lit"]);
      programs.ray = program(RAY_VS, RAY_FS, ["mvp", "colour"]);
      shared.ray = gl.createBuffer();  // the controllers' rays, refilled every VR frame
      shared.sky = upload(G.sphereMesh(32));
      shared.proxy = upload(G.surfaceMesh(G.proxyGrid(PROXY_ROWS, world.camera_height)));
      shared.disc = upload({positions: new Float32Array([-1, -1, 0, 1, -1, 0, -1, 1, 0, 1, 1, 0]),
                            indices: new Uint32Array([0, 1, 2, 2, 1, 3]), vertices: 4});
      gl.disable(gl.CULL_FACE);  // the world frame is left-handed: both faces are seen
    }

    /* A lost context (a GPU reset, too many pages with WebGL) takes every GL object with
     * it: nothing is drawn until it is restored; then the programs, buffers, textures and
     * meshes are made again from what the loader keeps (the decoded images and grids). */
    function watchContext() {
      canvas.addEventListener("webglcontextlost", function (e) {
        e.preventDefault();  // without it the browser never offers the context back
        r.lost = true;
        events.lost();
      });
      canvas.addEventListener("webglcontextrestored", function () {
        programs = {}; textures = table(); meshes = table(); shared = {};
        setup();
        r.lost = false;
        events.restored();
      });
    }

    /* GPU resources of what is on screen only: the current scene, a walk's target and the
     * neighbours drawn with them. */
    function keepOnly(id, place) {
      var keep = table(); keep[place.scene] = 1; if (place.walk) keep[place.walk.target] = 1;
      keep[id] = 1;
      neighbours(place.scene).forEach(function (n) { keep[n.id] = 1; });
      Object.keys(textures).forEach(function (k) {
        if (!keep[k]) { gl.deleteTexture(textures[k]); delete textures[k]; }
      });
      Object.keys(meshes).forEach(function (k) {
        if (!keep[k]) { release(meshes[k]); delete meshes[k]; r.source.dropGrid(k); }
      });
    }

    /* The scenes linked from `id` that have depth and are loaded, with their offset from
     * it (world units, its frame), nearest first, at most NEIGHBOURS. */
    function neighbours(id) {
      var here = positions[id];
      if (!here || !r.source) return [];
      return world.links.filter(function (l) {
        return l.from === id && positions[l.to] && r.source.image(l.to) && r.source.grid(l.to);
      }).map(function (l) {
        var there = positions[l.to];
        return {id: l.to, offset: [there[0] - here[0], there[1] - here[1]]};
      }).sort(function (a, b) {
        return Math.hypot(a.offset[0], a.offset[1]) - Math.hypot(b.offset[0], b.offset[1]);
      }).slice(0, NEIGHBOURS);
    }

    function texture(id, place) {
      if (textures[id]) return textures[id];
      var t = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, t);
      gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB, gl.RGB, gl.UNSIGNED_BYTE, r.source.image(id));
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
      textures[id] = t;
      keepOnly(id, place);
      return t;
    }

    function meshOf(id, place) {
      var grid = r.source.grid(id);
      if (!grid) return shared.proxy;
      if (!meshes[id]) { meshes[id] = upload(G.surfaceMesh(grid)); keepOnly(id, place); }
      return meshes[id];
    }

    /* `part`: "surface" (what the scene saw), "standIns" (what it did not), else all. */
    function drawMesh(mesh, mvp, shift, scale, part) {
      var s = programs.surface;
      var first = part === "standIns" ? mesh.surface : 0;
      var count = part === "surface" ? mesh.surface : mesh.count - first;
      if (!count) return;
      gl.uniformMatrix4fv(s.uni.mvp, false, mvp);
      gl.uniform3f(s.uni.shift, shift[0], shift[1], shift[2]);
      gl.uniform1f(s.uni.scale, scale);
      gl.bindBuffer(gl.ARRAY_BUFFER, mesh.vbo);
      gl.vertexAttribPointer(s.p, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, mesh.ibo);
      gl.drawElements(gl.TRIANGLES, count, mesh.type, first * mesh.size);
    }

    function bindPanorama(id, place) {
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, texture(id, place));
      gl.uniform1i(programs.surface.uni.pano, 0);
    }

    /* One scene seen from `at` (its own frame): the sky at infinity, its surface, with
     * `others` the linked scenes' surfaces where they show what it did not see (pushed
     * back by NEIGHBOUR_BEHIND of their distance, so that where both saw a place its own
     * wins), and last its stand-ins only where no surface is drawn (the stencil's 0). */
    function drawSurfaces(id, mvp, at, place, others) {
      gl.depthRange(1, 1);  // the sky lies behind everything
      drawMesh(shared.sky, mvp, [at[0], at[1], 0], SKY);
      gl.depthRange(0, 1);
      var own = meshOf(id, place);
      gl.enable(gl.STENCIL_TEST);
      gl.stencilFunc(gl.ALWAYS, 1, 0xff);
      gl.stencilOp(gl.KEEP, gl.KEEP, gl.REPLACE);
      drawMesh(own, mvp, [0, 0, 0], 1, "surface");
      if (others.length) {
        gl.depthRange(NEIGHBOUR_BEHIND, 1);
        others.forEach(function (n) {
          bindPanorama(n.id, place);
          drawMesh(meshOf(n.id, place), G.multiply(mvp, G.translation(n.offset[0], n.offset[1], 0)),
                   [0, 0, 0], 1, "surface");
        });
        gl.depthRange(0, 1);
        bindPanorama(id, place);
      }
      gl.stencilFunc(gl.EQUAL, 0, 0xff);
      gl.stencilOp(gl.KEEP, gl.KEEP, gl.KEEP);
      drawMesh(own, mvp, [0, 0, 0], 1, "standIns");
      gl.disable(gl.STENCIL_TEST);
    }

    /* Scene `id` from `at`, over what is drawn with weight `alpha`. A blended scene first
     * lays down its depth alone, so only its nearest surface is blended in, once; the
     * scene drawn whole is drawn with its neighbours' surfaces. */
    function drawScene(id, camera, at, alpha, place) {
      var mvp = G.multiply(camera, G.translation(-at[0], -at[1], 0));
      // (not in VR, nor during a walk, whose frames must keep up with its clock)
      var others = alpha < 1 || !r.meshes || inXR || place.walk ? [] : neighbours(id);
      if (alpha === 1) r.neighboursDrawn = others.length;
      gl.useProgram(programs.surface.prog);
      gl.enableVertexAttribArray(programs.surface.p);
      bindPanorama(id, place);
      gl.clear(gl.DEPTH_BUFFER_BIT | gl.STENCIL_BUFFER_BIT);
      if (alpha < 1) {
        gl.colorMask(false, false, false, false);
        drawSurfaces(id, mvp, at, place, others);
        gl.colorMask(true, true, true, true);
        gl.clear(gl.STENCIL_BUFFER_BIT);
        gl.enable(gl.BLEND);
        gl.blendColor(0, 0, 0, alpha);
        gl.blendFunc(gl.CONSTANT_ALPHA, gl.ONE_MINUS_CONSTANT_ALPHA);
      }
      drawSurfaces(id, mvp, at, place, others);
      gl.disable(gl.BLEND);
    }

    /* What is on screen, through `camera` (the current scene's frame, relative to the eye,
     * to clip space): the walk's two scenes, or the current one from the eye. */
    function drawWorld(camera, place) {
      gl.enable(gl.DEPTH_TEST);
      gl.depthFunc(gl.LEQUAL);
      gl.clearColor(0, 0, 0, 1);
      gl.clear(gl.COLOR_BUFFER_BIT);
      var w = place.walk;
      if (!w) { drawScene(place.scene, camera, place.eye, 1, place); return; }
      if (w.mix < 1) drawScene(place.scene, camera, w.eyeA, 1, place);
      if (w.mix > 0) drawScene(w.target, camera, w.eyeB, w.mix < 1 ? w.mix : 1, place);
    }

    /* The page's view: basis `b` and frustum `f` (unroll-geometry's). */
    r.draw = function (place, b, f) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.viewport(0, 0, canvas.width, canvas.height);
      drawWorld(G.multiply(G.perspective(f.tanX, f.tanY, NEAR, FAR), G.rotation(b)), place);
    };

    /* The hotspots' discs (`markers`: {radius, spots: [{at, lit}]}) just above the floor. */
    function drawMarkers(camera, eye, markers) {
      var m = programs.marker, mvp = G.multiply(camera, G.translation(-eye[0], -eye[1], 0));
      gl.useProgram(m.prog);
      gl.enableVertexAttribArray(m.p);
      gl.uniformMatrix4fv(m.uni.mvp, false, mvp);
      gl.uniform1f(m.uni.radius, markers.radius);
      gl.bindBuffer(gl.ARRAY_BUFFER, shared.disc.vbo);
      gl.vertexAttribPointer(m.p, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, shared.disc.ibo);
      markers.spots.forEach(function (spot) {
        gl.uniform3f(m.uni.centre, spot.at[0], spot.at[1], spot.at[2] + 0.002);
        gl.uniform1f(m.uni.lit, spot.lit ? 1 : 0);
        gl.drawElements(gl.TRIANGLES, shared.disc.count, shared.disc.type, 0);
      });
    }

    /* This frame's controller rays, [{ends: [x0, y0, z0, x1, y1, z1], lit}], for drawRays. */
    var rays = [];
    r.setRays = function (lines) {
      rays = lines;
      var ends = [];
      lines.forEach(function (line) { ends.push.apply(ends, line.ends); });
      gl.bindBuffer(gl.ARRAY_BUFFER, shared.ray);
      gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(ends), gl.DYNAMIC_DRAW);
    };

    /* The rays as lines, drawn after the scene and the discs with the depth test on
     * (hidden only behind nearer surfaces). */
    function drawRays(camera, eye) {
      var p = programs.ray;
      gl.useProgram(p.prog);
      gl.enableVertexAttribArray(p.p);
      gl.uniformMatrix4fv(p.uni.mvp, false, G.multiply(camera, G.translation(-eye[0], -eye[1], 0)));
      gl.bindBuffer(gl.ARRAY_BUFFER, shared.ray);
      gl.vertexAttribPointer(p.p, 3, gl.FLOAT, false, 0, 0);
      rays.forEach(function (ray, i) {
        var c = ray.lit ? RAY_LIT : RAY_UNLIT;
        gl.uniform3f(p.uni.colour, c[0], c[1], c[2]);
        gl.drawArrays(gl.LINES, 2 * i, 2);
      });
    }

    /* A VR frame into `framebuffer`: per view {viewport, camera} the scene, the discs
     * (`markers`, none while walking) and the rays; each eye clears its own half only. */
    r.drawEyes = function (framebuffer, views, place, markers) {
      inXR = true;
      gl.bindFramebuffer(gl.FRAMEBUFFER, framebuffer);
      gl.enable(gl.SCISSOR_TEST);
      views.forEach(function (v) {
        var vp = v.viewport;
        gl.viewport(vp.x, vp.y, vp.width, vp.height);
        gl.scissor(vp.x, vp.y, vp.width, vp.height);
        drawWorld(v.camera, place);
        if (markers) drawMarkers(v.camera, place.eye, markers);
        drawRays(v.camera, place.eye);
      });
      gl.disable(gl.SCISSOR_TEST);
      inXR = false;
    };

    try {
      setup();
    } catch (e) {
      // A shader the driver refuses leaves the 2-D view rather than none. This context is
      // let go, and the 2-D view takes a fresh canvas (a canvas keeps its first kind).
      console.warn("Unroll: WebGL shaders failed, drawing in 2-D instead: " + e.message);
      var lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
      return null;
    }
    watchContext();
    return r;
  }

  Unroll.renderer = {create: create};
})(window.Unroll = window.Unroll || {});
