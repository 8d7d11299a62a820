"""Geometry of the viewpoint warp: properties, closed forms, brute force and ground truth."""

import math

import cv2
import numpy as np
import pytest

from editor.geometry import equirect, synth
from editor import warp
from editor.geometry.equirect import PAD, PanoramaFormatError
from editor.warp import Proxy, WarpParameterError


def gradient_pano(h=64, dtype=np.uint8, channels=3):
    """A pano that is smooth everywhere, including across the seam and the poles."""
    d = equirect.directions(equirect.column_yaws(2 * h)[None, :], equirect.row_pitches(h)[:, None])
    img = 0.5 + 0.4 * np.stack([d[..., 0], d[..., 1], d[..., 2]], -1)
    img = np.concatenate([img, img[..., :1]], -1)[..., :channels]
    if dtype == np.float32:
        return img.astype(np.float32)
    scale = 255 if dtype == np.uint8 else 65535
    return np.rint(img * scale).astype(dtype)


def brute_force_source(d, c, camera_height=None):
    """March a ray from c along d and bisect the first crossing of the proxy."""
    def inside(t):
        p = c + t * d
        if camera_height is not None and p[2] < -camera_height:
            return False
        return p @ p < 1.0
    lo, hi = 0.0, 4.0
    ts = np.linspace(lo, hi, 4001)
    for a, b in zip(ts[:-1], ts[1:]):
        if inside(a) and not inside(b):
            lo, hi = a, b
            break
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if inside(mid) else (lo, mid)
    return c + lo * d


def test_step_zero_is_identity():
    img = gradient_pano()
    assert np.array_equal(warp.warp_panorama(img, 37.0, 0.0), img)
    assert np.array_equal(warp.warp_panorama(img, 0.0, 0.0, "floor", 0.3), img)


def test_tiny_step_is_nearly_identity_and_maps_are_exact_at_small_steps():
    img = gradient_pano(128)
    out = warp.warp_panorama(img, 10.0, 1e-4)
    assert np.abs(out.astype(int) - img).max() <= 1


@pytest.mark.parametrize("proxy", ["sphere", "floor"])
def test_yaw_360_equals_yaw_0_and_negative_yaws_wrap(proxy):
    img = gradient_pano(128)
    assert np.array_equal(warp.warp_panorama(img, 360.0, 0.3, proxy),
                          warp.warp_panorama(img, 0.0, 0.3, proxy))
    assert np.array_equal(warp.warp_panorama(img, -90.0, 0.3, proxy),
                          warp.warp_panorama(img, 270.0, 0.3, proxy))


@pytest.mark.parametrize("yaw", [0.0, 90.0, 33.3, -141.7])
def test_point_straight_ahead_and_behind_keep_their_direction(yaw):
    # Rays along the motion hit the sphere on the line of motion: same direction.
    d = equirect.directions(np.array([yaw, yaw + 180.0]), 0.0)
    c = 0.6 * np.array([math.cos(math.radians(yaw)), math.sin(math.radians(yaw)), 0.0])
    px, py, pz, _ = warp.trace(d[:, 0], d[:, 1], d[:, 2], c[0], c[1], Proxy.make())
    src_yaw, src_pitch = equirect.angles(np.stack([px, py, pz], -1))
    assert np.allclose((src_yaw - [yaw, yaw + 180.0] + 180) % 360 - 180, 0, atol=1e-9)
    assert np.allclose(src_pitch, 0, atol=1e-9)


def test_equator_closed_form_law_of_sines():
    # On the equator, the source angle α of output angle θ satisfies sin(θ - α) = s·sin θ.
    s = 0.7
    theta = np.radians(np.linspace(-179, 179, 359))
    px, py, _, _ = warp.trace(np.cos(theta), np.sin(theta), np.zeros_like(theta), s, 0.0,
                              Proxy.make())
    alpha = np.arctan2(py, px)
    assert np.allclose(alpha, theta - np.arcsin(s * np.sin(theta)), atol=1e-12)


@pytest.mark.parametrize("proxy,height", [("sphere", None), ("floor", 0.3), ("floor", 0.6)])
def test_maps_agree_with_brute_force_ray_cast(proxy, height):
    shape = (256, 512)
    yaw, step = 57.0, 0.45
    src_yaw, src_pitch = warp.source_directions(shape, yaw, step, proxy, height)
    rng = np.random.default_rng(1)
    c = step * np.array([math.cos(math.radians(yaw)), math.sin(math.radians(yaw)), 0.0])
    out_yaws, out_pitches = equirect.column_yaws(shape[1]), equirect.row_pitches(shape[0])
    for _ in range(40):
        y, x = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        d = equirect.directions(out_yaws[x], out_pitches[y])
        p = brute_force_source(d, c, height)
        yaw_bf, pitch_bf = equirect.angles(p)
        dyaw = (src_yaw[y, x] - yaw_bf + 180) % 360 - 180
        assert abs(dyaw) * math.cos(math.radians(pitch_bf)) < 2e-3, (y, x)
        assert abs(src_pitch[y, x] - pitch_bf) < 2e-3, (y, x)


@pytest.mark.parametrize("proxy,height", [("sphere", None), ("floor", 0.3)])
@pytest.mark.parametrize("yaw,step", [(0.0, 0.4), (90.0, 0.3), (-123.4, 0.6)])
def test_ground_truth_on_the_proxy_world(proxy, height, yaw, step):
    """Warping the proxy world's render at the origin gives its render at the new point."""
    width = 512
    src = synth.render_proxy_world(0, 0, width, height).image
    x, y = step * math.cos(math.radians(yaw)), step * math.sin(math.radians(yaw))
    truth = synth.render_proxy_world(x, y, width, height)
    out = warp.warp_panorama(src, yaw, step, proxy, height)
    err = np.abs(out.astype(float) - truth.image)
    # Exact up to bilinear sampling; the floor disk rim is a hard edge, skip a band there.
    interior = np.ones(err.shape[:2], bool)
    if height is not None:
        edge = cv2.morphologyEx((truth.label == synth.FLOOR).astype(np.uint8),
                                cv2.MORPH_GRADIENT, np.ones((5, 5), np.uint8))
        interior = edge == 0
    assert err[interior].mean() < 1.5
    assert np.percentile(err[interior], 99) < 8
    # And the unwarped source is far worse: the test has teeth.
    assert np.abs(src.astype(float) - truth.image)[interior].mean() > 4 * err[interior].mean()


def test_floor_proxy_beats_sphere_on_the_floor_of_the_demo_world():
    width, step = 512, 0.35
    src = synth.render_demo(0, 0, width, supersample=2).image
    truth = synth.render_demo(step, 0, width, supersample=2)
    floor = truth.label == synth.FLOOR
    errs = {}
    for proxy in ("sphere", "floor"):
        out = warp.warp_panorama(src, 0.0, step, proxy, 0.3)
        errs[proxy] = np.abs(out.astype(float) - truth.image)[floor].mean()
    unwarped = np.abs(src.astype(float) - truth.image)[floor].mean()
    assert errs["floor"] < 0.7 * errs["sphere"], errs
    assert errs["sphere"] < unwarped


@pytest.mark.parametrize("proxy", ["sphere", "floor"])
def test_seam_and_poles_are_clean(proxy):
    img = gradient_pano(128)
    out = warp.warp_panorama(img, 12.0, 0.5, proxy).astype(float)
    across = np.abs(out[:, 0] - out[:, -1]).mean()
    inside = np.abs(np.diff(out, axis=1)).mean()
    assert across < 3 * inside + 0.5
    u, v, = warp.source_directions(img.shape, 12.0, 0.5, proxy)
    assert np.isfinite(u).all() and np.isfinite(v).all()
    # The pole of this pano is one colour, so the warped pole rows must be too.
    assert out[0].std(axis=0).max() < 2.0 and out[-1].std(axis=0).max() < 2.0


@pytest.mark.parametrize("proxy", ["sphere", "floor"])
def test_stretch_map_conserves_solid_angle(proxy):
    """The warp is a bijection of the sphere of directions: ∫ stretch dΩ = 4π."""
    shape = (512, 1024)
    s = warp.stretch_map(shape, 40.0, 0.5, proxy)
    pitch = np.radians(equirect.row_pitches(shape[0]))[:, None]
    d_omega = np.cos(pitch) * (2 * math.pi / shape[1]) * (math.pi / shape[0])
    assert abs((s * d_omega).sum() - 4 * math.pi) < 0.01 * 4 * math.pi


def test_stretch_magnifies_ahead_and_squeezes_behind():
    shape = (256, 512)
    s = warp.stretch_map(shape, 90.0, 0.5)
    row = shape[0] // 2
    yaws = equirect.column_yaws(shape[1])
    ahead, behind = np.argmin(abs(yaws - 90)), np.argmin(abs(yaws + 90))
    assert s[row, ahead] == pytest.approx(0.25, rel=0.01)   # (1 - s)^2
    assert s[row, behind] == pytest.approx(2.25, rel=0.01)  # (1 + s)^2
    assert np.allclose(warp.stretch_map(shape, 0, 0.0), 1.0)


def test_stretch_matches_numerical_jacobian():
    # Source solid angle of a tiny output patch, measured from the hit points.
    s, eps = 0.5, 1e-4
    for yaw_o, pitch_o in [(20.0, 10.0), (150.0, -40.0), (-70.0, 60.0)]:
        for proxy in (Proxy.make(), Proxy.make("floor", 0.3)):
            corners = equirect.directions(np.array([yaw_o, yaw_o + eps, yaw_o]),
                                          np.array([pitch_o, pitch_o, pitch_o + eps]))
            px, py, pz, st = warp.trace(corners[:, 0], corners[:, 1], corners[:, 2], s, 0.0, proxy)
            src = np.stack([px, py, pz], -1)
            src /= np.linalg.norm(src, axis=1, keepdims=True)
            area_src = np.linalg.norm(np.cross(src[1] - src[0], src[2] - src[0]))
            area_out = np.linalg.norm(np.cross(corners[1] - corners[0], corners[2] - corners[0]))
            assert st[0] == pytest.approx(area_src / area_out, rel=1e-3)


@pytest.mark.parametrize("dtype,channels", [(np.uint8, 1), (np.uint8, 4), (np.uint16, 3),
                                            (np.float32, 3)])
def test_dtype_and_channels_are_kept(dtype, channels):
    img = gradient_pano(64, dtype, channels)
    out = warp.warp_panorama(img, 45.0, 0.3)
    assert out.dtype == img.dtype and out.shape == img.shape
    ref = warp.warp_panorama(gradient_pano(64, np.float32, channels), 45.0, 0.3)
    scale = {np.uint8: 255, np.uint16: 65535, np.float32: 1}[dtype]
    assert np.abs(out / scale - ref).max() < 2 / 255


def test_grayscale_2d_is_kept():
    img = gradient_pano(64)[..., 0]
    assert warp.warp_panorama(img, 0, 0.2).shape == img.shape


@pytest.mark.parametrize("bad", [np.zeros((64, 100, 3), np.uint8), np.zeros((64, 128, 3)),
                                 np.zeros((64, 128, 2), np.uint8), np.zeros((1, 2), np.uint8)])
def test_bad_images_are_rejected(bad):
    with pytest.raises(PanoramaFormatError):
        warp.warp_panorama(bad, 0, 0.3)


@pytest.mark.parametrize("kwargs", [dict(step=1.0), dict(step=-0.1), dict(step=float("nan")),
                                    dict(step=0.3, proxy="cube"),
                                    dict(step=0.3, proxy="floor", camera_height=1.2),
                                    dict(step=0.3, proxy="floor", camera_height=0.0)])
def test_bad_parameters_are_rejected(kwargs):
    with pytest.raises(WarpParameterError):
        warp.warp_panorama(gradient_pano(), 0, **kwargs)


def test_cached_and_cold_warps_are_identical():
    img = gradient_pano(128)
    warp.clear_caches()
    cold = warp.warp_panorama(img, 90.0, 0.4, "floor")
    assert np.array_equal(warp.warp_panorama(img, 90.0, 0.4, "floor"), cold)
    # A yaw reached by rolling the yaw-0 map equals one traced from scratch.
    rolled = warp.warp_panorama(img, 180.0, 0.4, "floor")
    warp.clear_caches()
    assert np.array_equal(warp.warp_panorama(img, 180.0, 0.4, "floor"), rolled)
    fractional = warp.warp_panorama(img, 180.7, 0.4, "floor")
    assert np.abs(fractional.astype(int) - rolled).mean() < 2


def exact_lookup(shape, yaw, step, proxy, height, rows):
    """Source pixel coordinates, source pitch and stretch of output `rows`, traced in float64."""
    h, w = shape
    d = equirect.directions(equirect.column_yaws(w)[None, :], equirect.row_pitches(h)[rows, None])
    c = step * np.array([math.cos(math.radians(yaw)), math.sin(math.radians(yaw))])
    px, py, pz, stretch = warp.trace(d[..., 0], d[..., 1], d[..., 2], c[0], c[1],
                                     Proxy.make(proxy, height))
    src_yaw, src_pitch = equirect.angles(np.stack([px, py, pz], -1))
    u, v = equirect.pixel_coords(src_yaw, src_pitch, w, h)
    return u, v, src_pitch, stretch


@pytest.mark.parametrize("width,proxy,height,step", [
    (256, "sphere", None, 0.4), (256, "floor", 0.3, 0.9), (1024, "sphere", None, 0.9),
    (1024, "floor", 0.6, 0.9), (1024, "floor", 0.3, 0.7), (4096, "floor", 0.05, 0.9)])
def test_yaws_off_the_pixel_grid_are_exact_to_well_under_a_pixel(width, proxy, height, step):
    """Off-grid yaws interpolate the yaw-0 maps. Against a float64 trace their tables are off
    by their 1/32-px fixed point (≤ 0.022 px on its own) plus < 0.01 px of interpolation."""
    shape = (width // 2, width)
    for yaw in (37.0, 1234.5 * 360 / width):  # a dial yaw, and half a column off the grid
        smap = warp.warp_sampling_map(shape, yaw, step, proxy, height)
        table_u, table_v = cv2.convertMaps(smap.map1, smap.map2, cv2.CV_32FC1)
        stretch = warp.stretch_map(shape, yaw, step, proxy, height)
        err, octaves = [], []
        for r0 in range(0, shape[0], 128):
            rows = slice(r0, r0 + 128)
            u, v, pitch, st = exact_lookup(shape, yaw, step, proxy, height, rows)
            du = (table_u[rows] - PAD - u + width / 2) % width - width / 2
            # In source pixels along the sphere: a column near a pole is a short step.
            err.append(np.hypot(du * np.cos(np.radians(pitch)), table_v[rows] - PAD - v))
            octaves.append(np.abs(np.log2(stretch[rows] / st)))
            if height is not None:  # it jumps at the rim, where float32 and float64 may differ
                octaves[-1] = octaves[-1][abs(pitch + math.degrees(math.asin(height))) > 1e-3]
        err, octaves = np.concatenate(err), np.concatenate(octaves)
        assert err.max() < 0.04 and err.mean() < 0.015, (yaw, err.max(), err.mean())
        assert octaves.max() < 0.01, (yaw, octaves.max())  # stretch images step 1/64 octave


def test_a_new_yaw_off_the_pixel_grid_is_not_traced(monkeypatch):
    img = gradient_pano(128)
    warp.clear_caches()
    warp.warp_panorama(img, 0.0, 0.4, "floor")
    monkeypatch.setattr(warp, "_relative_maps", lambda *args: pytest.fail("traced a map"))
    out = warp.warp_panorama(img, 37.3, 0.4, "floor")  # met first: tables made band by band
    assert np.array_equal(warp.warp_panorama(img, 37.3, 0.4, "floor"), out)  # kept whole
    assert warp.stretch_map(img.shape, 37.3, 0.4, "floor").shape == img.shape[:2]
    monkeypatch.undo()
    # The pixels of sampling at the exactly traced coordinates, to rounding.
    u, v = equirect.pixel_coords(*warp.source_directions(img.shape, 37.3, 0.4, "floor"),
                                 img.shape[1], img.shape[0])
    assert np.abs(out.astype(int) - equirect.sample_float(img, u, v)).max() <= 1


def test_perspective_view_matches_direction_lookup():
    pano = gradient_pano(256, np.float32)
    view = warp.perspective_view(pano, 30.0, 20.0, 90.0, 64, 48)
    assert view.shape == (48, 64, 3)
    d = warp.view_directions(30.0, 20.0, 90.0, 64, 48)
    expected = 0.5 + 0.4 * d  # the gradient pano stores the direction itself
    assert np.abs(view - expected).max() < 0.01
    # The centre of the view looks at (yaw, pitch).
    centre = warp.view_directions(30.0, 20.0, 90.0, 2, 2).mean(axis=(0, 1))
    yaw, pitch = equirect.angles(centre)
    assert yaw == pytest.approx(30.0, abs=1e-4) and pitch == pytest.approx(20.0, abs=1e-4)


def test_perspective_view_across_seam_and_pole():
    pano = gradient_pano(256, np.float32)
    for yaw, pitch in [(180.0, 0.0), (-179.0, 85.0), (0.0, -90.0)]:
        view = warp.perspective_view(pano, yaw, pitch, 100.0, 64, 48)
        d = warp.view_directions(yaw, pitch, 100.0, 64, 48)
        assert np.abs(view - (0.5 + 0.4 * d)).max() < 0.02


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(yaw=st.floats(-720, 720, allow_nan=False), step=st.floats(0, 0.99),
       floor=st.booleans(), height=st.floats(0.05, 0.95))
def test_any_move_gives_finite_maps_and_a_positive_stretch(yaw, step, floor, height):
    shape = (32, 64)
    proxy = "floor" if floor else "sphere"
    h = height if floor else None
    src_yaw, src_pitch = warp.source_directions(shape, yaw, step, proxy, h)
    s = warp.stretch_map(shape, yaw, step, proxy, h)
    assert np.isfinite(src_yaw).all() and np.isfinite(src_pitch).all()
    assert np.isfinite(s).all() and (s > 0).all()
    assert (np.abs(src_pitch) <= 90.0001).all()
    out = warp.warp_panorama(gradient_pano(32), yaw, step, proxy, h)
    assert out.shape == (32, 64, 3) and out.dtype == np.uint8


@pytest.mark.parametrize("pitch", [0.0, 10.0, 33.3, 60.0, 75.0, 89.0, 90.0, -50.0, -89.5])
@pytest.mark.parametrize("hfov,size", [(90.0, (1280, 720)), (120.0, (800, 500)), (75.0, (333, 201)),
                                       (40.0, (640, 480))])
def test_a_new_pitch_s_interpolated_coordinates_match_the_exact_trace(pitch, hfov, size):
    """Coarse samples interpolated, traced exactly where that errs (the pole, the seam
    behind it): within 0.6 px of a full trace everywhere on the sphere (a longitude error
    times the cosine of the latitude), longitude taken round the seam. The viewer's
    ViewSampler gives the same maps."""
    from editor.geometry import perspective
    w, h = size
    u, v = perspective.perspective_coords((2048, 4096), 0.0, pitch, hfov, w, h,
                                          interpolated=True)
    ue, ve = perspective._exact_coords(pitch, hfov, w, h, 4096, 2048)
    ve = np.clip(ve, 0, 2047)
    du = np.abs((u - ue + 2048) % 4096 - 2048) * np.sin(np.pi * (ve + 0.5) / 2048)
    dv = np.abs(v - ve)
    assert max(du.max(), dv.max()) < 0.6
    assert u.min() >= -0.5 and u.max() <= 4096 and v.min() >= 0 and v.max() <= 2047
    sampler = perspective.ViewSampler()
    sampler.coords((2048, 4096), 120.0, -pitch / 2, hfov, w, h)  # its arrays, reused
    su, sv = sampler.coords((2048, 4096), 0.0, pitch, hfov, w, h)
    assert np.array_equal(su, u) and np.array_equal(sv, v)


@pytest.mark.parametrize("yaw", [0.0, 0.01, 90.0, 179.99, 180.0, 271.3, 359.99, -45.0, 725.0])
def test_a_turn_wraps_every_longitude_back_onto_the_panorama(yaw):
    """_turned (a threshold and one weighted add) is u0 + the yaw's shift modulo W, in
    [0, W] (W itself only where float rounding lands on it: BORDER_WRAP reads it as 0)."""
    from editor.geometry import perspective
    w = 4096
    u0 = np.random.default_rng(1).uniform(0, w, (90, 160)).astype(np.float32)
    u0[0, :3] = (0.0, np.nextafter(np.float32(w), 0), w / 2)
    scratch, out = np.empty_like(u0), np.empty_like(u0)
    turned = perspective._turned(u0, yaw, w, out, scratch)
    assert turned is out and turned.min() >= 0 and turned.max() <= w
    shift = (yaw % 360.0) * w / 360.0
    expected = (u0.astype(np.float64) + shift) % w
    gap = np.abs(turned - expected)
    assert np.minimum(gap, w - gap).max() < 1e-3


@pytest.fixture(scope="module")
def demo_1024():
    return synth.render_demo(0, 0, 1024).image


@pytest.mark.parametrize("yaw,pitch", [(0, 0), (100, 45), (250, 75), (30, 90), (170, -90),
                                       (300, -60), (45, 61)])
def test_the_viewer_s_frames_match_the_exact_view(demo_1024, yaw, pitch):
    """The viewer's fast path (interpolated maps, opaque BGRA, reused arrays) draws what
    the exact trace does: under a tenth of a grey level on average, a few at worst (an
    edge's pixel), and the pole (the middle of a view straight up or down) as sharp."""
    from editor.geometry.perspective import ViewSampler, opaque_bgra, perspective_view
    fast = ViewSampler().view(opaque_bgra(demo_1024), yaw, pitch, 90, 640, 360)
    assert fast.shape == (360, 640, 4) and (fast[..., 3] == 255).all()
    exact = perspective_view(demo_1024, yaw, pitch, 90, 640, 360)
    diff = np.abs(fast[..., :3].astype(int) - exact.astype(int))
    assert diff.mean() < 0.1 and diff.max() <= 6
    assert diff[150:210, 290:350].max() <= 2  # round the middle: the pole at ±90°
