/* Unroll web viewer, VR (Unroll.xr): a WebXR session that draws the scene per eye through
 * its mesh, with the headset's own view and projection matrices, so the stereo comes from
 * the depth; the world is scaled so that the eye is XR_EYE metres above the floor. The
 * hotspots are discs on the floor, lit when a controller points at one; select walks there.
 */
(function (Unroll) {
  "use strict";
  var G = Unroll.geometry;
  var XR_EYE = 1.6;          // metres from the floor to the eye in VR: sets the world's scale
  var HOTSPOT_RADIUS = 0.05; // world units, the hotspot discs drawn in VR and hit by pointing
  var RAY_LENGTH = 3;        // metres: a controller's ray in VR when it points at no hotspot

  /* `host`, the viewer: `place` and `view` (what is shown, where it looks), hotspots()
   * (the current scene's: {link, at}), advance(now) (a walk's step), select(link),
   * offered(), started(), ended(), failed(message) and drawn(views). */
  function create(renderer, world, host) {
    var gl = renderer.gl;
    var xr = {session: null, space: null, layer: null, yaw: 0, views: 0, frames: 0, lit: null,
              drawnRays: 0};

    function offer() {
      if (!renderer.webgl || !navigator.xr || !navigator.xr.isSessionSupported) return;
      navigator.xr.isSessionSupported("immersive-vr").then(function (ok) {
        if (ok) host.offered();
      }, function () {});
    }

    function toggle() {
      if (xr.session) { xr.session.end(); return; }
      var session;
      navigator.xr.requestSession("immersive-vr").then(function (s) {
        session = s;
        // Made XR-compatible at creation; asking again can wait for a device forever.
        var compatible = (gl.getContextAttributes() || {}).xrCompatible;
        return compatible || !gl.makeXRCompatible ? null : gl.makeXRCompatible();
      }).then(function () {
        xr.layer = new XRWebGLLayer(session, gl);
        session.updateRenderState({baseLayer: xr.layer, depthNear: renderer.near,
                                   depthFar: renderer.far});
        return session.requestReferenceSpace("local");  // its origin: the eye at the start
      }).then(function (space) {
        xr.session = session; xr.space = space; xr.yaw = host.view.yaw;
        session.addEventListener("select", select);
        session.addEventListener("end", function () { xr.session = null; host.ended(); });
        host.started();
        session.requestAnimationFrame(frame);
      }).catch(function (e) {
        if (session) session.end();
        host.failed(e.message);
      });
    }

    function metres() { return XR_EYE / world.camera_height; }

    function frame(now, xrFrame) {
      var session = xrFrame.session || xr.session;
      if (!xr.session) return;
      session.requestAnimationFrame(frame);
      var pose = xrFrame.getViewerPose(xr.space);
      if (!pose) return;
      var place = host.place;
      host.advance(now);
      var rays = pointRays(xrFrame);
      var toXR = G.toXR(metres(), xr.yaw);
      var views = pose.views.map(function (v) {
        return {viewport: xr.layer.getViewport(v),
                camera: G.multiply(v.projectionMatrix, G.multiply(v.transform.inverse.matrix, toXR))};
      });
      var markers = place.walk ? null : {radius: HOTSPOT_RADIUS, spots: host.hotspots().map(
        function (hs) { return {at: hs.at, lit: hs.link === xr.lit}; })};
      renderer.drawEyes(xr.layer.framebuffer, views, place, markers);
      xr.views += views.length;
      xr.drawnRays += rays * views.length;
      xr.frames++;
      host.drawn(pose.views.length);
    }

    /* The hotspot a controller's ray passes within HOTSPOT_RADIUS of, nearest first, and how
     * far along the ray it ends there (where it meets the disc's floor, or past its nearest
     * approach); the ray in the current scene's frame. */
    function hotspotOnRay(origin, dir) {
      var best = null;
      host.hotspots().forEach(function (hs) {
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

    function rayOf(xrFrame, source) {
      var pose = source && source.targetRaySpace && xrFrame.getPose(source.targetRaySpace, xr.space);
      if (!pose) return null;
      var m = pose.transform.matrix, k = metres(), eye = host.place.eye;
      var o = G.fromXR(k, xr.yaw, [m[12], m[13], m[14]]);
      var d = G.fromXR(1, xr.yaw, [-m[8], -m[9], -m[10]]);
      var n = Math.hypot(d[0], d[1], d[2]) || 1;
      return {origin: [o[0] + eye[0], o[1] + eye[1], o[2]], dir: [d[0] / n, d[1] / n, d[2] / n]};
    }

    /* This frame's rays, handed to the renderer as lines (how many: the result), and the
     * hotspot lit: the first one pointed at. No hotspot is hit while walking; `gaze` and
     * `screen` sources light hotspots but draw no line (none from the eye itself). */
    function pointRays(xrFrame) {
      var lines = [];
      xr.lit = null;
      Array.prototype.forEach.call(xr.session.inputSources || [], function (source) {
        var ray = rayOf(xrFrame, source);
        if (!ray) return;
        var hit = host.place.walk ? null : hotspotOnRay(ray.origin, ray.dir);
        var t = hit ? hit.end : RAY_LENGTH / metres(), o = ray.origin, d = ray.dir;
        xr.lit = xr.lit || (hit && hit.link);
        if (source.targetRayMode === "gaze" || source.targetRayMode === "screen") return;
        lines.push({lit: !!hit, ends: [o[0], o[1], o[2], o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]]});
      });
      renderer.setRays(lines);
      return lines.length;
    }

    function select(e) {
      var ray = rayOf(e.frame, e.inputSource), hit = ray && hotspotOnRay(ray.origin, ray.dir);
      if (hit) host.select(hit.link);
    }

    return {
      offer: offer, toggle: toggle,
      active: function () { return !!xr.session; },
      end: function () { if (xr.session) xr.session.end(); },
      state: function () {
        return {active: !!xr.session, frames: xr.frames, views: xr.views, rays: xr.drawnRays,
                pointing: xr.lit ? xr.lit.to : null};
      }
    };
  }

  Unroll.xr = {create: create};
})(window.Unroll = window.Unroll || {});
