"""The depth warp (mesh, z-buffer, holes) against a naive numpy z-buffer splat, same run.

The splat projects every source pixel to its nearest output pixel and keeps the nearest
(np.minimum.at), which is the cheapest forward warp there is and leaves cracks wherever the
move magnifies; the mesh warp covers those and marks only true disocclusions. Also the
quality of both against the demo world rendered at the new viewpoint: PSNR, and for the mesh
warp also how well its holes match the truly disoccluded pixels (the tests' oracle) and the
error of its warped depth. Run:

    python benchmarks/bench_depth.py [--width 2048] [--step 0.4] [--yaw 30]
"""

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, timeit  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor.geometry.depth_warp import _project, depth_warp  # noqa: E402


def naive_splat(image, depth, yaw, step):
    h, w = depth.shape
    u, v, key = _project(depth, yaw, step)
    px = np.rint(u).astype(np.int64) % w
    py = np.clip(np.rint(v).astype(np.int64), 0, h - 1)
    pix = (py * w + px).ravel()
    zbuf = np.full(h * w, np.inf)
    z = key.ravel()
    np.minimum.at(zbuf, pix, z)
    win = z <= zbuf[pix]
    out = np.zeros((h * w, 3), np.uint8)
    out[pix[win]] = image.reshape(-1, 3)[win]
    covered = np.isfinite(zbuf)
    return out.reshape(h, w, 3), ~covered.reshape(h, w)


def psnr(a, b, mask):
    mse = ((a.astype(float) - b.astype(float))[mask] ** 2).mean()
    return 10 * math.log10(255 ** 2 / mse)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--step", type=float, default=0.4)
    ap.add_argument("--yaw", type=float, default=30.0)
    args = ap.parse_args()
    src = synth.render_demo(0.0, 0.0, args.width)
    a = math.radians(args.yaw)
    truth = synth.render_demo(args.step * math.cos(a), args.step * math.sin(a), args.width)
    t_splat = timeit(lambda: naive_splat(src.image, src.depth, args.yaw, args.step))[0]
    t_mesh = timeit(lambda: depth_warp(src.image, src.depth, args.yaw, args.step))[0]
    splat, splat_holes = naive_splat(src.image, src.depth, args.yaw, args.step)
    mesh = depth_warp(src.image, src.depth, args.yaw, args.step)
    print(f"depth warp, demo world {args.width}×{args.width // 2}, step {args.step} towards "
          f"{args.yaw:g}° — {machine()}")
    print(f"  naive z-buffer splat   {t_splat * 1000:7.0f} ms   1.00×   uncovered "
          f"{splat_holes.mean() * 100:5.2f} %   PSNR where covered "
          f"{psnr(splat, truth.image, ~splat_holes):.1f} dB")
    print(f"  mesh warp (this)       {t_mesh * 1000:7.0f} ms   {t_mesh / t_splat:.2f}×   holes "
          f"{mesh.holes.mean() * 100:5.2f} %   PSNR outside holes "
          f"{psnr(mesh.image, truth.image, ~mesh.holes):.1f} dB")
    precision, recall, median, p95 = mesh_quality(src, truth, mesh, (args.step * math.cos(a),
                                                                     args.step * math.sin(a)))
    print(f"  mesh warp holes vs the truly disoccluded (within 2 px): precision {precision:.3f}, "
          f"recall {recall:.3f}; warped depth error {median * 100:.4f} % median, "
          f"{p95 * 100:.3f} % 95th percentile")
    stall = longest_gil_hold(lambda: depth_warp(src.image, src.depth, args.yaw, args.step))
    print(f"  mesh warp's longest hold of the GIL (gap of a 1 ms heartbeat thread): "
          f"{stall * 1000:.0f} ms")
    estimation(args.width)


def longest_gil_hold(fn, repeat=3):
    """The longest gap between the beats of a thread that sleeps 1 ms at a time while `fn`
    runs: how long `fn` keeps other Python threads (the editor's event loop) waiting."""
    import threading
    import time

    worst = 0.0
    for _ in range(repeat):
        gaps, stop = [0.0], threading.Event()

        def beat():
            last = time.perf_counter()
            while not stop.is_set():
                time.sleep(0.001)
                now = time.perf_counter()
                gaps.append(now - last)
                last = now
        thread = threading.Thread(target=beat)
        thread.start()
        fn()
        stop.set()
        thread.join()
        worst = max(worst, max(gaps))
    return worst


def mesh_quality(src, truth, mesh, position):
    """Hole precision and recall against the oracle, as tests/test_depth_warp.py measures
    them, and the median and 95th percentile of the warped depth's relative error."""
    import cv2

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from test_depth_warp import truly_hidden

    hidden = truly_hidden(src, truth, position)
    kernel = np.ones((5, 5), np.uint8)
    near_hidden = cv2.dilate(hidden.astype(np.uint8), kernel) > 0
    near_holes = cv2.dilate(mesh.holes.astype(np.uint8), kernel) > 0
    core = cv2.erode(hidden.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    precision = (mesh.holes & near_hidden).sum() / max(mesh.holes.sum(), 1)
    recall = (core & near_holes).sum() / max(core.sum(), 1)
    both = ~mesh.holes & np.isfinite(truth.depth) & np.isfinite(mesh.depth)
    rel = np.abs(mesh.depth[both] - truth.depth[both]) / truth.depth[both]
    return precision, recall, float(np.median(rel)), float(np.percentile(rel, 95))


def estimation(width):
    """Depth from a model: the tiling, alignment and merge around a trivial 518² model (the
    test suite's oracle), so the figure is the pipeline's own cost; a real model adds its
    own inference time × 12 views."""
    import tempfile

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from test_depth_model import oracle_model

    from editor.restoration.depth_model import estimate_depth, load_depth_model
    render = synth.render_demo(0.0, 0.0, width)
    code = np.clip(np.rint(255 * np.clip(0.3 / render.depth, 0, 1)), 0, 255).astype(np.uint8)
    encoded = np.repeat(code[:, :, None], 3, axis=2)
    with tempfile.TemporaryDirectory() as tmp:
        model = load_depth_model(oracle_model(Path(tmp) / "m.onnx"))
        t = timeit(lambda: estimate_depth(model, encoded, 0.3), repeat=3)[0]
    print(f"  depth estimation, 12 views of 512² + alignment + merge at {width}×{width // 2}, "
          f"a trivial model: {t:.2f} s (plus 12 × the model's own inference)")


if __name__ == "__main__":
    main()
