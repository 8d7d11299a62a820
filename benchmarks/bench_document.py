"""World file: save, open and size for a 50-scene 2048×1024 world, and the size of a world
imported from a tour against the tour.

Every scene has a panorama, a distorted panorama, a stretch map and a
thumbnail, as spawned scenes do. The tour comparison imports a Pannellum tour of the real
panoramas in ../shared/data/panoramas when that folder exists. Run:

    python benchmarks/bench_document.py [--scenes 50] [--width 2048] [--lossless]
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
from editor.world import document  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor import warp  # noqa: E402
from editor.world.model import ImageRef, Lineage, Scene, World  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=50)
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--lossless", action="store_true", help="PNG panoramas instead of JPEG")
    args = ap.parse_args()
    w = args.width
    base = synth.render_demo(0, 0, w).image
    world = World("bench")
    world.lossless = args.lossless
    side = int(np.ceil(np.sqrt(args.scenes)))
    for i in range(args.scenes):
        yaw = (i * 37) % 360
        pano = np.roll(base, i * 17, axis=1)  # distinct content per scene
        distorted = warp.warp_panorama(pano, yaw, 0.3)
        world.add_scene(Scene(f"s{i + 1}", f"scene {i + 1}", (0.3 * (i % side), 0.3 * (i // side)),
                              (i % side, i // side), "prompt",
                              Lineage(parent="s1" if i else None, yaw=yaw, step=0.3),
                              ImageRef(pano), None, ImageRef(distorted),
                              ImageRef(warp.stretch_map(pano.shape, yaw, 0.3))))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.world"
        t = time.perf_counter()
        doc = document.save_world(world, path)
        first = time.perf_counter() - t
        world.update_scene("s7", title="renamed")
        world.update_scene("s9", panorama=ImageRef(np.roll(base, 5, axis=1)))
        t = time.perf_counter()
        doc.save(world)
        incremental = time.perf_counter() - t
        doc.close()
        size = path.stat().st_size
        t = time.perf_counter()
        opened, doc = document.open_world(path)
        open_s = time.perf_counter() - t
        t = time.perf_counter()
        opened.scenes[f"s{(args.scenes + 1) // 2}"].panorama.get()
        load_one = time.perf_counter() - t
        doc.close()
    print(f"world file, {args.scenes} scenes of {w}×{w // 2} (panorama + distorted + stretch "
          f"+ thumbnail, {'PNG' if args.lossless else 'JPEG 95'} panoramas) — {machine()}")
    print(f"  first save (all images)          {first:7.2f} s")
    print(f"  incremental save (1 image, 1 title) {incremental * 1000:6.0f} ms")
    print(f"  open (no image decoded)          {open_s * 1000:7.1f} ms")
    print(f"  load one panorama on demand      {load_one * 1000:7.1f} ms")
    print(f"  file size                        {size / 2**20:7.1f} MiB "
          f"({size / args.scenes / 2**20:.2f} MiB per scene)")

    tour_vs_world()


def tour_vs_world():
    """Import a Pannellum tour of real JPEG panoramas; the world file against the tour."""
    import json
    import shutil

    from editor import tours
    shared = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "panoramas"
    jpegs = sorted(shared.glob("*.jpg"))
    if not jpegs:
        print("tour vs world: ../shared/data/panoramas not found, skipped")
        return
    with tempfile.TemporaryDirectory() as tmp:
        tour = Path(tmp) / "tour"
        tour.mkdir()
        scenes = {}
        for p in jpegs:
            shutil.copy(p, tour / p.name)
            scenes[p.stem] = {"type": "equirectangular", "panorama": p.name, "title": p.stem}
        (tour / "tour.json").write_text(json.dumps({"default": {"firstScene": jpegs[0].stem,
                                                                "title": "Crystals"},
                                                    "scenes": scenes}))
        tour_bytes = sum(p.stat().st_size for p in tour.iterdir())
        world = tours.import_tour(tour)
        path = Path(tmp) / "imported.world"
        document.save_world(world, path).close()
        size = path.stat().st_size
    print(f"tour vs world: {len(jpegs)} real 2048×1024 JPEG panoramas, Pannellum tour "
          f"{tour_bytes / 2**20:.1f} MiB → world file {size / 2**20:.1f} MiB "
          f"({size / tour_bytes:.2f}× the tour)")


if __name__ == "__main__":
    main()
