"""Restoration quality and speed on held-out pairs with ground truth.

Pairs are sphere-world pairs (`tools/pairs.py`, `sphere_pair`) at 1024×512 from textures the
learned model never saw: the held-out real panoramas (if ../shared/data/panoramas is
there) and a demo-world seed not used in training. PSNR and SSIM against the true view,
in the stretched region (where the stretch map says detail was lost) and in the rest.
Then depth-warp pairs with holes (`depth_pair`) in the held-out demo world: the input
is the inpainted warp as a depth spawn leaves it; PSNR inside the holes, in the
stretched region outside them and in all of the rest. `--v1 FILE` adds a row for an
unroll-restorer-v1 model (the earlier shipped file). Speed at 2048×1024.

Run: python benchmarks/bench_restore.py [--data ../shared/data/panoramas] [--v1 FILE]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, timeit  # noqa: E402
from editor.world import images  # noqa: E402
from editor.restoration import restore  # noqa: E402
from editor import restore_onnx, warp  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor.restoration.restore import RestoreSettings  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
import pairs  # noqa: E402  (tools/pairs.py: ground-truth pairs and metrics)
from train_restorer import HELD_OUT, HELD_OUT_DEMO_SEED  # noqa: E402

MOVES = [(0.0, 0.3), (90.0, 0.45), (200.0, 0.6), (315.0, 0.35)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "panoramas")
    ap.add_argument("--v1", type=Path, help="an unroll-restorer-v1 model to compare")
    ap.add_argument("--model", type=Path, help="the learned model (default: the shipped one)")
    ap.add_argument("--moves", type=int, default=len(MOVES), help="use the first N moves")
    args = ap.parse_args()
    moves = MOVES[:args.moves]
    textures = [(f"demo seed {HELD_OUT_DEMO_SEED}",
                 synth.render_demo(0, 0, 2048, seed=HELD_OUT_DEMO_SEED).image)]
    for name in HELD_OUT:
        if (args.data / name).is_file():
            textures.append((name, images.load_panorama(args.data / name)))
    plain = RestoreSettings()
    backends = {"warp (no restoration)": (None, plain),
                "classical": (restore.get_restorer("classical"), plain)}
    if "learned" in restore.backend_names():
        learned = restore.get_restorer("learned")
        if args.v1:
            backends["learned v1"] = (learned, RestoreSettings(model=str(args.v1)))
        model = RestoreSettings(model=str(args.model) if args.model else None)
        contract = restore_onnx.load_model(model.model).contract  # unroll-restorer-vN
        backends[f"learned {contract.rsplit('-', 1)[1]}"] = (learned, model)
    rows = {name: {"ps": [], "ss": [], "pu": [], "du": []} for name in backends}
    for tname, tex in textures:
        for yaw, step in moves:
            p = pairs.sphere_pair(tex, yaw, step, 1024)
            lost = restore.missing_detail(p.stretch) > 0
            for name, (r, settings) in backends.items():
                out = p.distorted if r is None else r.restore(p.distorted, p.stretch, settings)
                rows[name]["ps"].append(pairs.psnr(out, p.truth, lost))
                rows[name]["ss"].append(pairs.ssim(out, p.truth, lost))
                rows[name]["du"].append(int(np.abs(out[~lost].astype(int)
                                               - p.distorted[~lost]).max()))
    print(f"restoration on {len(textures)} held-out textures × {len(moves)} moves, 1024×512 "
          f"({', '.join(t for t, _ in textures)}) — {machine()}")
    print(f"  {'backend':24s} {'PSNR stretched':>15s} {'SSIM stretched':>15s} "
          f"{'max change elsewhere':>21s}")
    for name, r in rows.items():
        print(f"  {name:24s} {np.mean(r['ps']):12.2f} dB {np.mean(r['ss']):15.4f} "
              f"{max(r['du']):21d}")
    holes = {name: {"in": [], "st": [], "out": []} for name in backends}
    frac = []
    for yaw, step in moves:
        p = pairs.depth_pair(HELD_OUT_DEMO_SEED, yaw, step, 1024)
        st = (restore.missing_detail(p.stretch) > 0) & ~p.holes
        frac.append(p.holes.mean())
        for name, (r, settings) in backends.items():
            out = p.distorted if r is None else r.restore(p.distorted, p.stretch, settings,
                                                          holes=p.holes)
            holes[name]["in"].append(pairs.psnr(out, p.truth, p.holes))
            holes[name]["st"].append(pairs.psnr(out, p.truth, st))
            holes[name]["out"].append(pairs.psnr(out, p.truth, ~p.holes))
    print(f"depth warps with holes: demo seed {HELD_OUT_DEMO_SEED} × {len(moves)} moves, "
          f"1024×512, {np.mean(frac) * 100:.1f} % holes (inpainted, as a depth spawn)")
    print(f"  {'backend':24s} {'PSNR holes':>11s} {'PSNR stretched':>15s} {'PSNR rest':>10s}")
    for name, r in holes.items():
        print(f"  {name:24s} {np.mean(r['in']):8.2f} dB {np.mean(r['st']):12.2f} dB "
              f"{np.mean(r['out']):7.2f} dB")
    img = synth.render_demo(0, 0, 2048).image
    d, s = warp.warp_panorama(img, 0, 0.4), warp.stretch_map(img.shape, 0, 0.4)
    for name, (r, settings) in backends.items():
        if r is not None:
            secs = timeit(lambda: r.restore(d, s, settings), repeat=3)[0]
            print(f"  {name} at 2048×1024: {secs:.2f} s")


if __name__ == "__main__":
    main()
