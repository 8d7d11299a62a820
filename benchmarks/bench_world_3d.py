"""One world in 3-D (issue 20): the glb of the demo world grown two rings from its exact
depth, against the demo's own ray caster.

The world: the demo world at --width (default 1024), then `unroll grow --rings 2 --step 0.4`
(12 spawns; only the root's depth is exact, every other scene's is carried). Its glb is
loaded back with trimesh and ray cast with Embree (`pip install -e '.[bench]'`) from 4
viewpoints between scenes at eye height; each ray's distance to the first surface is
compared with the true one (`synth._intersect_world`) for the rays whose true hit lies
inside the backdrop (the far field beyond it is painted on the backdrop by design, so not a distance to
compare). A ray that hits nothing where the truth has a surface counts as wrong.
Per scene, the fraction of its vertices below the floor (Y < −0.01).

    python benchmarks/bench_world_3d.py [--width 1024] [--seeds 0] [--rows 64]

Grown worlds are cached in $TMPDIR/unroll-bench-3d (delete it after changing spawns).
"""

import argparse
import io
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
from common import machine  # noqa: E402
from editor.geometry import mesh, one_surface, synth  # noqa: E402
from editor.geometry.equirect import column_yaws, directions, row_pitches  # noqa: E402
from editor.tours import mesh_export  # noqa: E402
from editor.ops import worlds  # noqa: E402
from editor.world import document  # noqa: E402

# Between scenes of a 0.4 grid: on a link, across a cell, and between the rings.
VIEWPOINTS = ((0.2, 0.0), (0.2, 0.2), (-0.2, 0.6), (0.6, -0.2))
BELOW = 0.01   # a vertex this far under the floor (Y = 0) is below it


def grown_world(seed: int, width: int, step: float) -> Path:
    cache = Path(tempfile.gettempdir()) / "unroll-bench-3d"
    cache.mkdir(exist_ok=True)
    path = cache / f"demo-{seed}-{width}-{step}.world"
    if not path.exists():
        part = path.with_suffix(".part.world")
        part.unlink(missing_ok=True)
        run = [sys.executable, "-m", "editor"]
        env = {**os.environ, "PYTHONPATH": str(HERE.parent)}
        document.save_world(worlds.demo_world(width, seed), part)
        subprocess.run(run + ["grow", str(part), "--rings", "2", "--step", str(step),
                              "--backend", "classical"], check=True, env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        part.rename(path)
    return path


def true_distances(seed, at, rays):
    world = synth.DemoWorld.generate(seed)
    t, *_ = synth._intersect_world(world, at[0], at[1], 0.0, rays[..., 0], rays[..., 1],
                                   rays[..., 2])
    return t


def glb_distances(mesh, at, rays, camera_height):
    """First-hit distances into the glb's triangles (inf: no hit)."""
    origin = np.array([at[1], camera_height, -at[0]])
    d = np.stack([rays[..., 1], rays[..., 2], -rays[..., 0]], -1).reshape(-1, 3)
    o = np.broadcast_to(origin, d.shape)
    where, ray_index, _ = mesh.ray.intersects_location(o, d, multiple_hits=False)
    out = np.full(len(d), np.inf)
    out[ray_index] = np.linalg.norm(where - origin, axis=1)
    return out.reshape(rays.shape[:-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--step", type=float, default=0.4)
    ap.add_argument("--rows", type=int, default=96, help="ray grid rows (× 2·rows)")
    args = ap.parse_args()
    import trimesh

    print(f"glb of the demo world grown 2 rings (step {args.step}, {args.width} px) — "
          f"{machine()}")
    rays = directions(column_yaws(2 * args.rows)[None, :], row_pitches(args.rows)[:, None])
    for seed in args.seeds:
        world_path = grown_world(seed, args.width, args.step)
        world, doc = document.open_world(world_path)
        t = time.perf_counter()
        data = mesh_export.glb_bytes(world)
        secs = time.perf_counter() - t
        scene = trimesh.load(io.BytesIO(data), file_type="glb", force="scene")
        triangles = sum(len(g.faces) for g in scene.geometry.values())
        below = []
        for node in scene.graph.nodes_geometry:
            transform, name = scene.graph[node]
            v = trimesh.transform_points(scene.geometry[name].vertices, transform)
            below.append((node.split(":")[0], float(np.mean(v[:, 1] < -BELOW))))
        merged = scene.to_mesh()
        backdrop = one_surface.Backdrop.round(np.array(
            [mesh.viewpoint(s.position, world.camera_height) for s in world.scenes.values()]))
        fractions, medians = [], []
        for at in VIEWPOINTS:
            truth = true_distances(seed, at, rays)
            got = glb_distances(merged, at, rays, world.camera_height)
            hit = rays * truth[..., None] + np.array([at[0], at[1], 0.0])
            inside = np.isfinite(truth) & ~backdrop.beyond(
                np.stack([hit[..., 1], hit[..., 2], -hit[..., 0]], -1))
            err = np.abs(got[inside] - truth[inside]) / truth[inside]
            err[~np.isfinite(err)] = np.inf
            fractions.append(float(np.mean(err <= 0.10)))
            medians.append(float(np.median(err)))
        worst = max(below, key=lambda b: b[1])
        print(f"  seed {seed}: {len(world.scenes)} scenes, {triangles} triangles, "
              f"{len(data) / 2**20:.1f} MiB, written in {secs:.1f} s"
              f", backdrop radius {backdrop.radius:.2f}")
        for at, f, m in zip(VIEWPOINTS, fractions, medians):
            print(f"    from ({at[0]:+.1f}, {at[1]:+.1f}): within 10 % {100 * f:5.1f} %, "
                  f"median error {100 * m:.2f} %")
        print(f"    all 4: within 10 % {100 * np.mean(fractions):.1f} % (target ≥ 97), "
              f"median {100 * np.median(medians):.2f} % (≤ 1)")
        print(f"    vertices below the floor: worst {worst[0]} {100 * worst[1]:.2f} %, "
              f"median scene {100 * np.median([b for _, b in below]):.2f} % (≤ 0.5)")


if __name__ == "__main__":
    main()
