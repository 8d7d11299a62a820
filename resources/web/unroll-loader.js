/* Unroll web viewer, loader (Unroll.loader): the scenes' panoramas and depth grids.
 *
 * They arrive as scripts — scenes/ID-W.js calls UnrollViewer.image, scenes/ID-depth.js
 * UnrollViewer.depth, which hand them to `image` and `depth` here — since browsers refuse
 * WebGL textures from file:// images. index.html names none of them, so this is their only
 * loader and each file is fetched (and its image decoded) once: the level the device can
 * hold as a texture, and the depth only where the device can draw its mesh.
 */
(function (Unroll) {
  "use strict";
  var G = Unroll.geometry;
  var LOAD_TIMEOUT = 60000;  // ms: from file:// a missing file fails at once; this is for a server
  // Maps keyed by scene id have no prototype, so an id such as "__proto__" is just a key.
  function table() { return Object.create(null); }

  /* `device` (the renderer) is read at each load: its `maxTexture`, and `meshes`, whether
   * it can draw a depth grid at all. */
  function create(world, device) {
    var scenes = table();
    world.scenes.forEach(function (s) { scenes[s.id] = s; });
    var images = table(), imageWaiting = table(), decoding = table();
    var depthUris = table(), grids = table(), depthWaiting = table(), noDepth = table();
    var scripts = table();
    var busy = 0;  // scripts and decodes under way: the tests wait till there are none

    function level(scene) {
      var max = device.maxTexture, best = scene.levels[scene.levels.length - 1];
      scene.levels.forEach(function (l) { if (l.width <= max && l.width > best.width) best = l; });
      if (best.width > max) best = scene.levels[scene.levels.length - 1];
      return best;
    }

    /* A document image: while the page loads, it holds the load event until decoded. */
    function decodeImage(uri, done, failed) {
      var img = document.createElement("img");
      busy++;
      img.hidden = true;
      img.alt = "";
      img.onload = function () { busy--; img.remove(); done(img); };
      img.onerror = function () { busy--; img.remove(); failed(); };
      document.body.appendChild(img);
      img.src = uri;
    }

    // Whatever waits for a scene's image or depth hears `true`, or `false` when it failed.
    function flush(waiting, id, value) {
      (waiting[id] || []).forEach(function (f) { f(value); });
      delete waiting[id];
    }

    function receiveImage(id, width, uri) {
      decoding[id] = true;
      decodeImage(uri, function (img) {
        delete decoding[id];
        if (images[id] && images[id].width >= img.width) return;
        images[id] = img;
        flush(imageWaiting, id, true);
      }, function () { delete decoding[id]; flush(imageWaiting, id, false); });
    }

    function receiveDepth(id, uri) {
      depthUris[id] = uri;
      if (depthWaiting[id]) decodeDepth(id);
    }

    /* A depth that cannot be had leaves the scene drawn through the floor proxy. */
    function depthFailed(id) { noDepth[id] = true; flush(depthWaiting, id, false); }

    function decodeDepth(id) {
      decodeImage(depthUris[id], function (img) {
        var c = document.createElement("canvas");
        c.width = img.width; c.height = img.height;
        var g = c.getContext("2d", {willReadFrequently: true});
        g.drawImage(img, 0, 0);
        grids[id] = G.depthGrid(g.getImageData(0, 0, c.width, c.height).data, c.width, c.height,
                                world.depth_encoding);
        flush(depthWaiting, id, true);
      }, function () { depthFailed(id); });
    }

    /* A script that fails to load, or runs without delivering what it was loaded for
     * (`arrived`), calls `failed` and is forgotten, so a later attempt fetches it again. */
    function addScript(file, arrived, failed) {
      if (scripts[file]) { scripts[file].failed.push(failed); return; }
      var s = document.createElement("script"), entry = scripts[file] = {el: s, failed: [failed]};
      var settled = false;
      busy++;
      function settle() { if (!settled) { settled = true; busy--; } }
      function fail() {
        settle();
        if (scripts[file] !== entry) return;
        delete scripts[file];
        s.remove();
        entry.failed.forEach(function (f) { f(); });
      }
      var timer = setTimeout(fail, LOAD_TIMEOUT);
      s.onerror = function () { clearTimeout(timer); fail(); };
      s.onload = function () { clearTimeout(timer); settle(); if (!arrived()) fail(); };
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
    function hasDepth(id) { return !!(device.meshes && scenes[id].depth && !noDepth[id]); }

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

    return {
      receiveImage: receiveImage, receiveDepth: receiveDepth, load: load, hasDepth: hasDepth,
      image: function (id) { return images[id]; },
      grid: function (id) { return grids[id]; },
      // A grid whose mesh left the GPU is dropped too; its URI stays, to decode it again.
      dropGrid: function (id) { delete grids[id]; },
      busy: function () { return busy; }
    };
  }

  Unroll.loader = {create: create};
})(window.Unroll = window.Unroll || {});
