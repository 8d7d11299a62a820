/* Unroll web viewer, geometry (Unroll.geometry): matrices, the view's frustum, the scenes'
 * surfaces (no DOM, no WebGL).
 *
 * A scene's surface is a grid of rows × 2·rows nodes round its viewpoint: node (i, j)
 * looks along the direction of the grid's pixel centre (yaw (j + 0.5)/cols·360° − 180°,
 * pitch 90° − (i + 0.5)/rows·180°, the panorama's convention) and lies at its distance.
 * With depth the distances and the quads that make the surface come from the exported
 * grid (editor/tours/web_depth.py: the editor's own cut at silhouettes); without depth
 * the grid is the floor proxy the editor walks through (the unit sphere cut by the floor
 * camera_height below the eye), all of it kept. Positions are in the world frame (x north,
 * y east, z up) relative to the viewpoint, one unit = one sphere radius.
 */
(function (Unroll) {
  "use strict";
  var PI = Math.PI;
  var SHEET_SKY = 1000;  // where the sky's nodes of a rubber sheet lie (world units)
  // A cut quad's kept triangle by its code (editor/geometry/mesh.py's HALVES): corners of
  // the quad's a b / c d, wound as its two triangles a c b and b c d are.
  var HALVES = [null, [0, 2, 1], [1, 2, 3], [0, 2, 3], [0, 3, 1]];

  // -- 4×4 matrices, column-major as WebGL and WebXR take them ------------------------------
  function multiply(a, b) {
    var out = new Float32Array(16);
    for (var c = 0; c < 4; c++) {
      for (var r = 0; r < 4; r++) {
        var s = 0;
        for (var k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
        out[c * 4 + r] = s;
      }
    }
    return out;
  }

  function translation(x, y, z) {
    var m = identity();
    m[12] = x; m[13] = y; m[14] = z;
    return m;
  }

  function identity() {
    var m = new Float32Array(16);
    m[0] = m[5] = m[10] = m[15] = 1;
    return m;
  }

  /* A symmetric perspective projection from the half-angle tangents of the view. */
  function perspective(tanX, tanY, near, far) {
    var m = new Float32Array(16);
    m[0] = 1 / tanX; m[5] = 1 / tanY;
    m[10] = -(far + near) / (far - near); m[11] = -1;
    m[14] = -2 * far * near / (far - near);
    return m;
  }

  /* The camera basis of a view looking at (yaw, pitch), degrees, in the world frame. */
  function basis(yawDeg, pitchDeg) {
    var y = yawDeg * PI / 180, p = pitchDeg * PI / 180;
    return {
      fwd: [Math.cos(p) * Math.cos(y), Math.cos(p) * Math.sin(y), Math.sin(p)],
      right: [-Math.sin(y), Math.cos(y), 0],
      up: [-Math.sin(p) * Math.cos(y), -Math.sin(p) * Math.sin(y), Math.cos(p)]
    };
  }

  /* The half-angle tangents of a view `hfovDeg` wide on a `width` × `height` screen. */
  function frustum(hfovDeg, width, height) {
    var tanX = Math.tan(hfovDeg * (PI / 180) / 2);
    return {tanX: tanX, tanY: tanX * height / Math.max(width, 1)};
  }

  /* World frame → GL eye space (x right, y up, looking down −z), rotation only. The world
   * frame is left-handed, so this flips handedness: the viewer draws both faces. */
  function rotation(b) {
    var m = identity();
    for (var k = 0; k < 3; k++) {
      m[k * 4] = b.right[k]; m[k * 4 + 1] = b.up[k]; m[k * 4 + 2] = -b.fwd[k];
    }
    return m;
  }

  /* World frame → WebXR's (x east, y up, −z ahead), `metres` per world unit, turned so
   * that the direction at `yawDeg` is straight ahead. */
  function toXR(metres, yawDeg) {
    var a = -yawDeg * PI / 180, c = Math.cos(a), s = Math.sin(a), m = identity();
    // Turn about z by a (north towards east), then north → −z, east → x, up → y.
    m[0] = s * metres; m[1] = 0; m[2] = -c * metres;        // image of world x
    m[4] = c * metres; m[5] = 0; m[6] = s * metres;         // image of world y
    m[8] = 0; m[9] = metres; m[10] = 0;                     // image of world z
    return m;
  }

  /* A point and a direction of WebXR's frame (arrays of 3) back in the world frame. */
  function fromXR(metres, yawDeg, p) {
    var a = yawDeg * PI / 180, c = Math.cos(a), s = Math.sin(a);
    var n = -p[2] / metres, e = p[0] / metres;  // north and east before the turn
    return [c * n - s * e, s * n + c * e, p[1] / metres];
  }

  // -- surfaces --------------------------------------------------------------------------------
  function nodeDirections(rows) {
    var cols = 2 * rows, dirs = new Float32Array(rows * cols * 3);
    for (var i = 0; i < rows; i++) {
      var p = PI / 2 - (i + 0.5) / rows * PI, cp = Math.cos(p), sp = Math.sin(p);
      for (var j = 0; j < cols; j++) {
        var y = (j + 0.5) / cols * 2 * PI - PI, k = 3 * (i * cols + j);
        dirs[k] = cp * Math.cos(y); dirs[k + 1] = cp * Math.sin(y); dirs[k + 2] = sp;
      }
    }
    return dirs;
  }

  /* The grid an exported depth PNG holds (RGBA pixels as a canvas reads them): distances
   * (Infinity for the sky) and per quad 2 = kept, 1 = filled, 0 = open. `coding` is the
   * bundle's own record of editor/tours/web_depth.py's coding (log2 distance over
   * log_min … log_max in 16 bits, `infinity` the sky's code; blue `kept` or `filled`),
   * so no number of it is copied here. Blue is read to the nearer of its codes. */
  function depthGrid(rgba, width, height, coding) {
    var n = width * height, dist = new Float32Array(n), quad = new Uint8Array(n);
    var half = new Uint8Array(n);
    var scale = (coding.log_max - coding.log_min) / (coding.infinity - 1);
    var kept = (coding.kept + coding.filled) / 2, filled = coding.filled / 2;
    for (var k = 0; k < n; k++) {
      var code = rgba[4 * k] * 256 + rgba[4 * k + 1], b = rgba[4 * k + 2];
      dist[k] = code === coding.infinity ? Infinity : Math.pow(2, code * scale + coding.log_min);
      quad[k] = b > kept ? 2 : b > filled ? 1 : 0;
      // A cut quad's kept triangle: 8 × its code over the quad's own (older bundles: 0).
      if (coding.half && quad[k] < 2) {
        half[k] = Math.min(4, Math.round((b - (quad[k] ? coding.filled : 0)) / coding.half));
      }
    }
    return {rows: height, cols: width, dist: dist, quad: quad, half: half};
  }

  /* The floor proxy's grid: what the editor warps and walks through without depth. */
  function proxyGrid(rows, cameraHeight) {
    var cols = 2 * rows, dirs = nodeDirections(rows), n = rows * cols;
    var dist = new Float32Array(n), quad = new Uint8Array(n);
    for (var k = 0; k < n; k++) {
      var dz = dirs[3 * k + 2], t = 1;
      if (cameraHeight > 0 && dz < 0) {
        var tf = cameraHeight / -dz, q2 = tf * tf * (1 - dz * dz);
        if (q2 + cameraHeight * cameraHeight <= 1) t = tf;
      }
      dist[k] = t;
      quad[k] = k < n - cols ? 2 : 0;
    }
    return {rows: rows, cols: cols, dist: dist, quad: quad};
  }

  /* Triangles of a grid: kept quads between their nodes (the surface, first); then the
   * stand-ins for what the scene never saw (`surface` counts the indices before them): a
   * filled quad (cut between two surfaces) closed at its nearest corner's distance (four
   * vertices of its own), as the editor's mesh export closes it, so that from the
   * viewpoint nothing shows through a silhouette, and between its own nodes a rubber
   * sheet behind that; a quad cut between a surface and the sky as a rubber sheet out to
   * SHEET_SKY; the sky's own quads left to the sky sphere. The renderer draws the
   * stand-ins only where no scene's surface is drawn: a step aside sees in a disocclusion
   * the neighbour that saw the place, else the silhouette's edge stretched (as the
   * editor's walk shows it), where the sky sphere would show the foreground again. */
  function surfaceMesh(grid) {
    var rows = grid.rows, cols = grid.cols, dirs = nodeDirections(rows), n = rows * cols;
    var filled = 0, k;
    for (k = 0; k < n; k++) if (grid.quad[k] === 1) filled++;
    var positions = new Float32Array(3 * (n + 4 * filled));
    var surface = new Uint32Array(6 * n), standIns = new Uint32Array(6 * (n + filled));
    var atSurface = 0, atStandIn = 0, extra = n;
    for (k = 0; k < n; k++) {
      var d = isFinite(grid.dist[k]) ? grid.dist[k] : SHEET_SKY;
      for (var c = 0; c < 3; c++) positions[3 * k + c] = dirs[3 * k + c] * d;
    }
    for (var i = 0; i < rows - 1; i++) {
      for (var j = 0; j < cols; j++) {
        var q = grid.quad[i * cols + j], jr = (j + 1) % cols;
        var corners = [i * cols + j, i * cols + jr, (i + 1) * cols + j, (i + 1) * cols + jr];
        var finite = corners.filter(function (node) { return isFinite(grid.dist[node]); }).length;
        if (!q && (finite === 0 || finite === 4)) continue;  // the sky, drawn by the sphere
        if (q === 2) { atSurface = quad(surface, atSurface, corners); continue; }
        var h = grid.half ? grid.half[i * cols + j] : 0;
        if (h) {  // the silhouette runs through this quad: its near triangle is surface
          var t = HALVES[h];
          surface[atSurface] = corners[t[0]]; surface[atSurface + 1] = corners[t[1]];
          surface[atSurface + 2] = corners[t[2]]; atSurface += 3;
        }
        atStandIn = quad(standIns, atStandIn, corners);
        if (q === 1) {
          atStandIn = quad(standIns, atStandIn,
                           closeAtNearest(corners, grid.dist, dirs, positions, extra));
          extra += 4;
        }
      }
    }
    var indices = new Uint32Array(atSurface + atStandIn);
    indices.set(surface.subarray(0, atSurface));
    indices.set(standIns.subarray(0, atStandIn), atSurface);
    return {positions: positions, indices: indices, surface: atSurface, vertices: extra};
  }

  /* The quad's two triangles, a c b and b c d, from `at` on. */
  function quad(indices, at, c) {
    indices[at] = c[0]; indices[at + 1] = c[2]; indices[at + 2] = c[1];
    indices[at + 3] = c[1]; indices[at + 4] = c[2]; indices[at + 5] = c[3];
    return at + 6;
  }

  function closeAtNearest(corners, dist, dirs, positions, first) {
    var near = Math.min(dist[corners[0]], dist[corners[1]], dist[corners[2]], dist[corners[3]]);
    return corners.map(function (node, m) {
      for (var c = 0; c < 3; c++) positions[3 * (first + m) + c] = dirs[3 * node + c] * near;
      return first + m;
    });
  }

  /* A unit sphere round the eye (the sky, drawn at infinity). */
  function sphereMesh(rows) {
    var grid = {rows: rows, cols: 2 * rows, dist: new Float32Array(2 * rows * rows).fill(1),
                quad: new Uint8Array(2 * rows * rows).fill(2)};
    for (var j = 0; j < grid.cols; j++) grid.quad[(rows - 1) * grid.cols + j] = 0;
    var mesh = surfaceMesh(grid);
    // Close the caps at the poles: one vertex at each, fanned to the first and last rows.
    var n = mesh.vertices, positions = new Float32Array(3 * (n + 2));
    positions.set(mesh.positions.subarray(0, 3 * n));
    positions[3 * n + 2] = 1; positions[3 * n + 5] = -1;
    var fans = [], cols = grid.cols, last = (rows - 1) * cols;
    for (j = 0; j < cols; j++) {
      fans.push(n, j, (j + 1) % cols, n + 1, last + (j + 1) % cols, last + j);
    }
    var indices = new Uint32Array(mesh.indices.length + fans.length);
    indices.set(mesh.indices); indices.set(fans, mesh.indices.length);
    return {positions: positions, indices: indices, surface: indices.length, vertices: n + 2};
  }

  Unroll.geometry = {
    multiply: multiply, translation: translation, perspective: perspective, basis: basis,
    frustum: frustum, rotation: rotation, toXR: toXR, fromXR: fromXR, depthGrid: depthGrid,
    proxyGrid: proxyGrid, surfaceMesh: surfaceMesh, sphereMesh: sphereMesh
  };
})(window.Unroll = window.Unroll || {});
