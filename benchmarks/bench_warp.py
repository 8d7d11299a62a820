"""Warp speed: 4096×2048 RGB, cold (maps traced) and cached, against a naive reference.

The reference is the straightforward implementation: full-resolution float64
numpy trigonometry for every pixel on every call, then cv2.remap. Also the
stretch map at a new yaw, and how far the remap tables of yaws off the pixel
grid (interpolated) and on it (rolled) are from the exact trace. Run:

    python benchmarks/bench_warp.py [--size 4096]
"""

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, timeit  # noqa: E402
from editor import warp  # noqa: E402
from editor.geometry.equirect import PAD, SamplingMap, pixel_coords  # noqa: E402


def naive_warp(image, yaw_deg, step):
    h, w = image.shape[:2]
    x, y = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    yaw = np.radians((x + 0.5) / w * 360.0 - 180.0)
    pitch = np.radians(90.0 - (y + 0.5) / h * 180.0)
    d = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], -1)
    c = step * np.array([math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg)), 0.0])
    b = d @ c
    t = -b + np.sqrt(b * b - c @ c + 1.0)
    p = c + t[..., None] * d
    src_yaw = np.degrees(np.arctan2(p[..., 1], p[..., 0]))
    src_pitch = np.degrees(np.arcsin(np.clip(p[..., 2], -1, 1)))
    u = ((src_yaw + 180.0) / 360.0 * w - 0.5).astype(np.float32)
    v = ((90.0 - src_pitch) / 180.0 * h - 0.5).astype(np.float32)
    return cv2.remap(image, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def table_error(shape, yaw, step, proxy):
    """How far the warp's tables are from the exact trace: max and mean distance (source
    pixels along the sphere), and the share of entries whose fixed point differs."""
    h, w = shape[:2]
    smap = warp.warp_sampling_map(shape, yaw, step, proxy)
    table_u, table_v = cv2.convertMaps(smap.map1, smap.map2, cv2.CV_32FC1)
    src_yaw, src_pitch = warp.source_directions(shape, yaw, step, proxy)  # traced for this yaw
    u, v = pixel_coords(src_yaw, src_pitch, w, h)
    du = (table_u - PAD - u + w / 2) % w - w / 2
    err = np.hypot(du * np.cos(np.radians(src_pitch)), table_v - PAD - v)
    exact = SamplingMap.from_coords(u, v, shape)
    differ = (smap.map2 != exact.map2) | (smap.map1 != exact.map1).any(axis=-1)
    return f"{err.max():.4f} / {err.mean():.4f} px, {differ.mean():.2%}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=4096)
    args = ap.parse_args()
    w = args.size
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (w // 2, w, 3), dtype=np.uint8)
    yaw, step = 90.0, 0.4

    naive, _ = timeit(lambda: naive_warp(image, yaw, step), repeat=3)

    def cold(proxy):
        warp.clear_caches()
        warp.warp_panorama(image, yaw, step, proxy)

    def cold_fractional():
        warp.clear_caches()
        warp.warp_panorama(image, 33.3, step)

    results = {
        "naive reference (sphere)": naive,
        "cold, sphere": timeit(lambda: cold("sphere"))[0],
        "cold, floor": timeit(lambda: cold("floor"))[0],
        "cold, sphere, yaw off the pixel grid": timeit(cold_fractional)[0],
    }
    warp.warp_panorama(image, yaw, step)
    results["cached, sphere"] = timeit(lambda: warp.warp_panorama(image, yaw, step), repeat=10)[0]
    # A yaw never used before, with the yaw-0 tables of (size, step, proxy) cached:
    # whole-column yaws are the yaw-0 tables rolled.
    warp.warp_panorama(image, 0.0, step)
    fresh = iter(k * 360.0 / 64 for k in range(1, 64))
    results["new yaw, (size, step, proxy) cached"] = timeit(
        lambda: warp.warp_panorama(image, next(fresh), step), repeat=8)[0]
    # The same off the pixel grid, as the direction dial gives: 37°, 38.37°, … (tables
    # interpolated from the yaw-0 maps).
    off_grid = iter(37.0 + k * 1.37 for k in range(64))
    results["new yaw off the pixel grid (37°), cached"] = timeit(
        lambda: warp.warp_panorama(image, next(off_grid), step), repeat=8)[0]
    print(f"warp {w}×{w // 2} RGB uint8 — {machine()}")
    for name, secs in results.items():
        ratio = naive / secs
        print(f"  {name:42s} {secs * 1000:8.1f} ms   {ratio:6.1f}× faster than naive"
              if name != "naive reference (sphere)" else f"  {name:42s} {secs * 1000:8.1f} ms")

    def cold_stretch():
        warp.clear_caches()
        warp.stretch_map(image.shape, 37.0, step)

    stretch_new = timeit(lambda: warp.stretch_map(image.shape, next(off_grid), step), repeat=8)[0]
    print(f"stretch map, new yaw off the pixel grid, cached: {stretch_new * 1000:.1f} ms "
          f"(cold: {timeit(cold_stretch, repeat=3)[0] * 1000:.1f} ms)")
    print("remap tables against the exact trace (max / mean distance in source pixels along "
          "the sphere, entries off the exact fixed point):")
    for proxy in ("sphere", "floor"):
        for name, yaw in (("37°", 37.0), ("half a column off the grid", 1234.5 * 360 / w),
                          ("whole columns (rolled)", 1234 * 360 / w)):
            print(f"  {proxy:6s} {name:26s} {table_error(image.shape, yaw, step, proxy)}")
        warp.clear_caches()
    ok = results["cold, sphere"] <= 0.5 and results["cached, sphere"] <= 0.08
    print("targets (cold ≤ 500 ms, cached ≤ 80 ms):", "met" if ok else "NOT met")


if __name__ == "__main__":
    main()
