"""Growing at scale: a 2-ring grow (12 cells) of the demo world, one at a time and side by
side, and what a single writer costs on a big world.

- quality: PSNR of every grown scene against the demo's true view from its place, for the
  plan's rule (a cell fuses scenes of earlier rings: any number of workers) against the
  one-at-a-time rule it replaced (a cell fuses every scene made before it);
- speed: `unroll grow --rings 2` as a fresh process with --workers 1 and 2 (and --ray
  local), wall time, speed-up, peak memory of its largest process; Ray's overhead per task;
- the writer: placing + saving one 1024-wide scene on worlds of 500 and 5,000 scenes.

    python benchmarks/bench_grow.py [--width 1024] [--backend auto] [--skip quality,ray,save]
"""

import argparse
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor.ops import grow, grow_plan, spawn  # noqa: E402
from editor.ops.worlds import demo_world  # noqa: E402
from editor.restoration.restore import RestoreSettings, resolve_backend  # noqa: E402
from editor.world import document  # noqa: E402
from editor.world.model import ImageRef, Lineage, Scene, World  # noqa: E402


def psnr(a, b) -> float:
    d = (a.astype(float) - b.astype(float)) ** 2
    return 10 * math.log10(255 ** 2 / d.mean())


def load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def quality(width: int, settings: RestoreSettings) -> None:
    print(f"quality: 2 rings from the demo world at {width}, exact depth, --sources near, "
          f"{resolve_backend(settings.backend)}")
    world = demo_world(width)
    truth: dict = {}
    means = {}
    for fuses in ("made", "rings"):
        grown = world.copy_structure()
        scores = []
        t0 = time.perf_counter()
        for g in grow.grow_scenes(grown, "s1", 2, 0.35, "auto", None, settings,
                                  sources="near", fuses=fuses):
            scene, _ = g.placed(grown)
            spawn.add_placed(grown, *g.placed(grown))
            if g.step.cell not in truth:
                truth[g.step.cell] = synth.render_demo(*scene.position, width,
                                                       supersample=synth.DEMO_SUPERSAMPLE).image
            scores.append(psnr(scene.panorama.get(), truth[g.step.cell]))
        means[fuses] = statistics.mean(scores)
        print(f"  fuses {fuses:5s}: {len(scores)} scenes, mean PSNR {means[fuses]:.2f} dB "
              f"(min {min(scores):.2f}), {time.perf_counter() - t0:.1f} s")
    print(f"  earlier rings only: {means['rings'] - means['made']:+.2f} dB (limit -0.30)")


def grow_once(path: Path, *extra) -> tuple[float, float]:
    """`unroll grow` as a user runs it, in a fresh process (imports and model loads paid
    by every way alike): its wall time and the peak memory of its largest process (the
    owner, or a worker it waited for) in MB."""
    import os
    import subprocess
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    t0 = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "editor", "grow", str(path), "--rings", "2",
                              *extra], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    assert child.returncode == 0, child.returncode
    return time.perf_counter() - t0, usage.ru_maxrss / 1024


def speed(width: int, backend: str, ray: bool, repeat: int) -> None:
    """Each way `repeat` times, taking turns (the machine's load moves under all alike)."""
    print(f"speed: unroll grow --rings 2 at {width}, --backend {backend} "
          f"(load before: {load()})")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base.world"
        before = demo_world(width)
        document.save_world(before, base).close()
        runs = [("--workers 1", ["--workers", "1"]), ("--workers 2", ["--workers", "2"])]
        if ray:
            runs.append(("--ray local", ["--ray", "local", "--workers", "2"]))
        times: dict = {label: [] for label, _ in runs}
        peaks: dict = {label: 0.0 for label, _ in runs}
        for k in range(repeat):
            for label, extra in runs:
                path = Path(tmp) / f"{label.split()[-1]}-{k}.world"
                shutil.copy(base, path)
                seconds, peak = grow_once(path, "--backend", backend, *extra)
                times[label].append(seconds)
                peaks[label] = max(peaks[label], peak)
                print(f"  {label:12s} {times[label][-1]:6.1f} s (load after: {load()})",
                      flush=True)
        one = statistics.median(times["--workers 1"])
        print(f"  the plan allows 2 workers {plan_bound(before, Path(tmp) / '1-0.world', 2):.2f}×"
              " (from the spawn times of the first --workers 1 run)")
        for label, seconds in times.items():
            print(f"  {label:12s} median {statistics.median(seconds):6.1f} s   "
                  f"{one / statistics.median(seconds):.2f}×")
    print("  peak memory of the largest process: " + ", ".join(
        f"{label} {mb:.0f} MB" for label, mb in peaks.items())
        + " (with --workers 1 the owner alone)")


def plan_bound(before: World, grown_path: Path, workers: int) -> float:
    """The speed-up the plan itself allows `workers` (their waits kept, this process's
    own work and the machine's other load left out), from the spawn times a grow recorded
    in its scenes' lineage: list scheduling in the plan's order."""
    world, doc = document.open_world(grown_path)
    doc.close()
    cost = {s.cell: s.lineage.seconds or 0.0 for s in world.scenes.values()
            if s.lineage.source == "spawn"}
    cells = [p for p in grow_plan.plan_cells(before, "s1", 2, 0.35, "near")
             if p.step.cell in cost]
    ends: dict = {}
    free = [0.0] * workers
    for p in cells:
        k = min(range(workers), key=free.__getitem__)
        start = max([free[k], *(ends.get(c, 0.0) for c in p.waits_for)])
        ends[p.step.cell] = free[k] = start + cost[p.step.cell]
    return sum(cost.values()) / max(ends.values())


def ray_overhead(width: int) -> None:
    """A task that returns at once, empty and with a ring-2 cell's inputs (the parent and 5
    other sources, panorama and depth each), on Ray."""
    from dataclasses import replace
    from editor.ops.grow_ray import RayExecutor
    world = demo_world(width)
    task = grow_plan.GrowSchedule(world, "s1", 1, 0.35, "auto", None,
                                  RestoreSettings(backend="classical"), "near").ready()[0]
    task = replace(task, others=tuple((f"o{k}", (0.0, 0.0), task.panorama, task.depth)
                                      for k in range(5)))
    inputs = task.panorama.nbytes + sum(a.nbytes + (d.nbytes if d is not None else 0)
                                        for _, _, a, d in task.others) + task.depth.nbytes
    executor = RayExecutor("local", 2, task_fn=_nothing)
    try:
        for f in [executor.submit(task) for _ in range(4)]:
            f.result()   # warm: the workers started
        for label, t in (("empty", replace_inputs(task)), ("a cell's inputs", task)):
            t0 = time.perf_counter()
            for f in [executor.submit(t) for _ in range(20)]:
                f.result()
            print(f"  Ray per task ({label}{f', {inputs / 1e6:.0f} MB' if t is task else ''}):"
                  f" {(time.perf_counter() - t0) / 20 * 1000:.1f} ms (2 at once)")
    finally:
        executor.close()


def replace_inputs(task):
    from dataclasses import replace
    return replace(task, panorama=task.panorama[:1, :2], depth=None, others=())


def _nothing(task) -> int:
    return 0


def writer(width: int, counts=(500, 5000)) -> None:
    """Placing + saving one spawned scene (its images encoded, the rows and links written)
    on a grid world of `n` small scenes."""
    print(f"the single writer: place + save one {width}-wide scene")
    small = synth.render_demo(0, 0, 64).image
    parent = demo_world(width)
    request = spawn.SpawnRequest("s1", 90.0, 0.35, "depth", settings=RestoreSettings(
        backend="classical"), cell=(1, 0))
    result = spawn.prepare_spawn(parent, request).run()
    for n in counts:
        side = math.ceil(math.sqrt(n))
        world = World("writer")
        world.set_grid_spacing(0.35)
        for i in range(n):
            c, r = i % side - side // 2, i // side - side // 2
            if (c, r) == (1, 0):
                continue
            world.add_scene(Scene(f"s{i + 1}", f"s{i + 1}", (-0.35 * r, 0.35 * c), (c, r), "",
                                  Lineage(source="test"), ImageRef(small)))
        for s in world.scenes.values():
            for dc, dr in ((1, 0), (0, 1)):
                other = world.scene_at((s.cell[0] + dc, s.cell[1] + dr))
                if other is not None:
                    world.add_link(s.id, other.id)
                    world.add_link(other.id, s.id)
        centre = world.scene_at((0, 0))
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "w.world"
            doc = document.save_world(world, path)
            times = []
            for k in range(3):
                moved = spawn.replace(result, request=spawn.replace(
                    request, parent=centre.id))
                t0 = time.perf_counter()
                scene = spawn.add_placed(world, *spawn.place_spawn(world, moved, True))
                document.save_world(world, path, doc)
                times.append(time.perf_counter() - t0)
                world.remove_scene(scene.id)
                document.save_world(world, path, doc)
            doc.close()
        print(f"  {n:5d} scenes, {len(world.links)} links: {min(times) * 1000:.0f} ms "
              f"(median {statistics.median(times) * 1000:.0f} ms) per scene")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--skip", default="", help="comma-separated: quality, speed, ray, save")
    ap.add_argument("--repeat", type=int, default=3, help="speed: runs of each, in turn")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    print(machine())
    try:
        import ray  # noqa: F401
        have_ray = "ray" not in skip
    except ImportError:
        have_ray = False
        print("(Ray is not installed: pip install -e '.[ray]'; its figures are left out)")
    if "quality" not in skip:
        quality(args.width, RestoreSettings(backend=args.backend))
    if "speed" not in skip:
        speed(args.width, args.backend, have_ray, args.repeat)
    if have_ray:
        ray_overhead(args.width)
    if "save" not in skip:
        writer(args.width)


if __name__ == "__main__":
    main()
