"""Export speed: a 50-scene 2048×1024 world to each bundle format.

Run: python benchmarks/bench_export.py [--scenes 50]
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor import tours  # noqa: E402
from editor.world.model import ImageRef, Scene, World  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=50)
    args = ap.parse_args()
    base = synth.render_demo(0, 0, 2048).image
    world = World("bench")
    side = int(np.ceil(np.sqrt(args.scenes)))
    for i in range(args.scenes):
        world.add_scene(Scene(f"s{i + 1}", f"scene {i + 1}", (0.35 * (i // side), 0.35 * (i % side)),
                              (i % side, i // side), panorama=ImageRef(np.roll(base, 13 * i, 1))))
    for i in range(1, args.scenes):
        if i % side:
            world.connect(f"s{i}", f"s{i + 1}")
    print(f"export of {args.scenes} scenes of 2048×1024 — {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in tours.FORMATS:
            for as_zip in (False, True):
                t = time.perf_counter()
                out = tours.export_world(world, Path(tmp) / f"{fmt}{'-zip' if as_zip else ''}",
                                          fmt, as_zip)
                secs = time.perf_counter() - t
                size = sum(p.stat().st_size for p in ([out] if out.is_file() else out.rglob("*"))
                           if p.is_file())
                print(f"  {fmt:10s} {'zip' if as_zip else 'folder':6s} {secs:6.1f} s  "
                      f"{size / 2**20:7.1f} MiB")


if __name__ == "__main__":
    main()
