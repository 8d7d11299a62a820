"""Restoration quality and speed on held-out pairs with ground truth.

Pairs are sphere-world pairs (`tools/pairs.py`, `sphere_pair`) at 1024×512 from textures the
learned model never saw: the held-out real panoramas (if ../shared/data/panoramas is
there) and a demo-world seed not used in training. PSNR and SSIM against the true view,
in the stretched region (where the stretch map says detail was lost) and in the rest.
Speed at 2048×1024.

Run: python benchmarks/bench_restore.py [--data ../shared/data/panoramas]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, timeit  # noqa: E402
from editor import images, restore, synth, warp  # noqa: E402
from editor.restore import RestoreSettings  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
import pairs  # noqa: E402  (tools/pairs.py: ground-truth pairs and metrics)
from train_restorer import HELD_OUT, HELD_OUT_DEMO_SEED  # noqa: E402

MOVES = [(0.0, 0.3), (90.0, 0.45), (200.0, 0.6), (315.0, 0.35)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "panoramas")
    args = ap.parse_args()
    textures = [(f"demo seed {HELD_OUT_DEMO_SEED}",
                 synth.render_demo(0, 0, 2048, seed=HELD_OUT_DEMO_SEED).image)]
    for name in HELD_OUT:
        if (args.data / name).is_file():
            textures.append((name, images.load_panorama(args.data / name)))
    backends = {"warp (no restoration)": None, "classical": restore.get_restorer("classical")}
    if "learned" in restore.backend_names():
        backends["learned"] = restore.get_restorer("learned")
    rows = {name: {"ps": [], "ss": [], "pu": [], "du": []} for name in backends}
    for tname, tex in textures:
        for yaw, step in MOVES:
            p = pairs.sphere_pair(tex, yaw, step, 1024)
            lost = restore.missing_detail(p.stretch) > 0
            for name, r in backends.items():
                out = p.distorted if r is None else r.restore(p.distorted, p.stretch,
                                                              RestoreSettings())
                rows[name]["ps"].append(pairs.psnr(out, p.truth, lost))
                rows[name]["ss"].append(pairs.ssim(out, p.truth, lost))
                rows[name]["du"].append(int(np.abs(out[~lost].astype(int)
                                               - p.distorted[~lost]).max()))
    print(f"restoration on {len(textures)} held-out textures × {len(MOVES)} moves, 1024×512 "
          f"({', '.join(t for t, _ in textures)}) — {machine()}")
    print(f"  {'backend':24s} {'PSNR stretched':>15s} {'SSIM stretched':>15s} "
          f"{'max change elsewhere':>21s}")
    for name, r in rows.items():
        print(f"  {name:24s} {np.mean(r['ps']):12.2f} dB {np.mean(r['ss']):15.4f} "
              f"{max(r['du']):21d}")
    img = synth.render_demo(0, 0, 2048).image
    d, s = warp.warp_panorama(img, 0, 0.4), warp.stretch_map(img.shape, 0, 0.4)
    for name, r in backends.items():
        if r is not None:
            secs = timeit(lambda: r.restore(d, s, RestoreSettings()), repeat=3)[0]
            print(f"  {name} at 2048×1024: {secs:.2f} s")


if __name__ == "__main__":
    main()
