/* Unroll web viewer, the 2-D view (Unroll.flat): without WebGL, or when its shaders fail,
 * the plain panorama drawn per pixel on a 2-D canvas, bilinear at full resolution (as the
 * editor samples it); a walk cross-fades the two scenes through the floor proxy. The same
 * calls as unroll-renderer's page view: draw(place, b, f), with `source` the loader.
 */
(function (Unroll) {
  "use strict";
  var PI = Math.PI;
  var MAX_TEXTURE = 2048;  // the largest level it takes, as if it were a texture limit

  function table() { return Object.create(null); }

  function create(canvas, world) {
    var ctx = canvas.getContext("2d");
    if (!ctx) {  // the canvas holds a WebGL context (whose shaders failed): a fresh copy
      var fresh = canvas.cloneNode(false);
      canvas.replaceWith(fresh);
      canvas = fresh;
      ctx = canvas.getContext("2d");
    }
    var height = world.camera_height;
    var r = {webgl: false, canvas: canvas, lost: false, source: null, maxTexture: MAX_TEXTURE,
             meshes: false};
    var pixels = table();

    function pixelsOf(id, place) {
      if (pixels[id]) return pixels[id];
      var img = r.source.image(id), c = document.createElement("canvas");
      c.width = img.width; c.height = img.height;
      var g = c.getContext("2d", {willReadFrequently: true});
      g.drawImage(img, 0, 0);
      var kept = table();  // hold at most the scenes on screen
      [place.scene, place.walk && place.walk.target].forEach(function (k) {
        if (k && pixels[k]) kept[k] = pixels[k];
      });
      pixels = kept;
      return (pixels[id] = {data: g.getImageData(0, 0, c.width, c.height).data, w: c.width, h: c.height});
    }

    /* Where the ray from (cx, cy) along d meets the floor proxy, as a direction (yaw, pitch)
     * from the viewpoint, into out. */
    function hitProxy(d, cx, cy, out) {
      var b = cx * d[0] + cy * d[1], t = -b + Math.sqrt(Math.max(b * b - cx * cx - cy * cy + 1, 0));
      var px = cx + t * d[0], py = cy + t * d[1], pz = t * d[2];
      if (height > 0 && d[2] < 0) {
        var tf = height / -d[2], qx = cx + tf * d[0], qy = cy + tf * d[1];
        if (qx * qx + qy * qy + height * height <= 1) { px = qx; py = qy; pz = -height; }
      }
      out[0] = Math.atan2(py, px); out[1] = Math.atan2(pz, Math.sqrt(px * px + py * py));
    }

    r.draw = function (place, b, f) {
      var W = canvas.width, H = canvas.height, walk = place.walk;
      var A = pixelsOf(place.scene, place), B = walk && walk.mix > 0 ? pixelsOf(walk.target, place) : null;
      var out = ctx.createImageData(W, H), o = out.data, d = [0, 0, 0], ang = [0, 0];
      var m = B ? walk.mix : 0, ea = walk ? walk.eyeA : [0, 0], eb = walk ? walk.eyeB : [0, 0];
      for (var y = 0; y < H; y++) {
        var vy = 1 - 2 * (y + 0.5) / H;
        for (var x = 0; x < W; x++) {
          var vx = 2 * (x + 0.5) / W - 1, k = 4 * (y * W + x);
          for (var c = 0; c < 3; c++) d[c] = b.fwd[c] + vx * f.tanX * b.right[c] + vy * f.tanY * b.up[c];
          if (walk) hitProxy(d, ea[0], ea[1], ang); else direction(d, ang);
          sample(A, ang, o, k, 1 - m, false);
          if (B) { hitProxy(d, eb[0], eb[1], ang); sample(B, ang, o, k, m, true); }
          o[k + 3] = 255;
        }
      }
      ctx.putImageData(out, 0, 0);
    };
    return r;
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

  Unroll.flat = {create: create};
})(window.Unroll = window.Unroll || {});
