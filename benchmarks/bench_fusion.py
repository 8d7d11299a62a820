"""A spawn fused from 4 sources against the same spawn from its parent alone, same run.

The demo world rendered exactly (with depth) at the parent (0, 0) and at three more scenes
around the new viewpoint (0.4, 0): (0.4, ±0.4) and (0.8, 0), i.e. a spawn into a cell with
neighbours on three sides. Times the whole spawn (warps, fusion, restoration) and the
quality of the distorted panorama against the truth rendered at the new viewpoint. Run:

    python benchmarks/bench_fusion.py [--width 2048] [--backend classical]
"""

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, timeit  # noqa: E402
from editor.ops import fusion, spawn  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor.world.model import ImageRef  # noqa: E402
from editor.restoration.restore import RestoreSettings  # noqa: E402


def psnr(a, b, mask=None):
    d = (a.astype(float) - b.astype(float)) ** 2
    return 10 * math.log10(255 ** 2 / (d[mask] if mask is not None else d).mean())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--backend", default="classical")
    args = ap.parse_args()
    parent = synth.render_demo(0.0, 0.0, args.width)
    truth = synth.render_demo(0.4, 0.0, args.width)
    others = []
    for position in [(0.4, 0.4), (0.8, 0.0), (0.4, -0.4)]:
        r = synth.render_demo(*position, args.width)
        others.append(fusion.SourceView(f"{position}", position, ImageRef(r.image),
                                        ImageRef(r.depth)))
    request = spawn.SpawnRequest("parent", 0.0, 0.4, "depth", 0.3,
                                 RestoreSettings(backend=args.backend))

    def alone():
        return spawn.spawn_scene(parent.image, request, parent_depth=parent.depth)

    def fused():
        return spawn.spawn_scene(parent.image, request, parent_depth=parent.depth,
                                 others=tuple(others))

    t_alone = timeit(alone, repeat=3)[0]
    t_fused = timeit(fused, repeat=3)[0]
    a, f = alone(), fused()
    seen = a.holes & ~f.holes
    print(f"spawn at {args.width}×{args.width // 2}, step 0.4, depth, {args.backend} "
          f"restoration — {machine()}")
    print(f"  parent alone     {t_alone:6.2f} s   1.00×   holes {a.holes.mean() * 100:5.2f} %   "
          f"PSNR {psnr(a.distorted, truth.image):.2f} dB")
    print(f"  fused, 4 sources {t_fused:6.2f} s   {t_fused / t_alone:.2f}×   holes "
          f"{f.holes.mean() * 100:5.2f} %   PSNR {psnr(f.distorted, truth.image):.2f} dB")
    print(f"  where only another source saw ({seen.mean() * 100:.2f} % of the pixels): "
          f"{psnr(f.distorted, truth.image, seen):.2f} dB fused, "
          f"{psnr(a.distorted, truth.image, seen):.2f} dB hole fill")
    print("  shares: " + fusion.describe(f.sources))


if __name__ == "__main__":
    main()
