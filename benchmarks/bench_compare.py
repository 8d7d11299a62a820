"""Compare mode on a large scene: time until the dialog is on screen, and until it is sharp.

A spawned 6144×3072 scene (random distorted and restored panoramas, the real stretch
map of a 0.35 step) is compared from the editor window (`MainWindow.compare`, as Ctrl+K
does). Measured per run: the time from the request until the dialog has painted its
views, the time until they show the full resolution, and the worst event-loop stall
in between (a 10 ms QTimer heartbeat, as in bench_gui.py).

Run: QT_QPA_PLATFORM=offscreen python benchmarks/bench_compare.py [--width 6144] [--runs 3]
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from PySide6.QtCore import QElapsedTimer, QTimer  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from bench_gui import Quiet  # noqa: E402
from common import machine  # noqa: E402
from editor.world import images  # noqa: E402
from editor import warp  # noqa: E402
from editor.ops import worlds  # noqa: E402
from editor.qt.app import MainWindow  # noqa: E402
from editor.world.model import ImageRef, Lineage, Scene  # noqa: E402


def large_spawned_world(width: int):
    rng = np.random.default_rng(0)
    shape = (width // 2, width, 3)
    distorted, restored = (rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(2))
    world = worlds.world_from_panorama(restored[::8, ::8].copy(), "compare", "", "bench")
    world.add_scene(Scene("s2", "Plaza → N", (0.35, 0.0), (0, -1), "",
                          Lineage(parent="s1", yaw=0.0, step=0.35, source="spawn"),
                          ImageRef(restored), ImageRef(images.thumbnail(restored)),
                          ImageRef(distorted), ImageRef(warp.stretch_map(shape, 0.0, 0.35))))
    return world


def compare_once(app, window, width: int):
    """(seconds to show, seconds to full resolution, worst stall in ms meanwhile)."""
    gaps, clock = [], QElapsedTimer()
    t = time.perf_counter()
    dialog = window.compare("s2")
    dialog.repaint()  # the first frame of every visible view
    shown = time.perf_counter() - t
    clock.start()
    last = [clock.elapsed()]

    def beat():
        gaps.append(clock.elapsed() - last[0])
        last[0] = clock.elapsed()

    timer = QTimer()
    timer.setInterval(10)
    timer.timeout.connect(beat)
    timer.start()
    while dialog.left.panorama.shape[1] < width:
        app.processEvents()
        time.sleep(0.001)
    dialog.repaint()
    sharp = time.perf_counter() - t
    timer.stop()
    dialog.close()
    app.processEvents()
    return shown, sharp, max(gaps, default=0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=6144)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    app = QApplication.instance() or QApplication([])
    with tempfile.TemporaryDirectory() as tmp:
        window = MainWindow(dialogs=Quiet(), recovery_folder=Path(tmp) / "rec")
        window.resize(1500, 900)
        window.show()
        window.session.set_world(large_spawned_world(args.width))
        for _ in range(10):
            app.processEvents()
        runs = [compare_once(app, window, args.width) for _ in range(args.runs)]
        shown, sharp, stall = (np.median(column) for column in zip(*runs))
        print(f"compare mode — {machine()}")
        print(f"  {args.width}×{args.width // 2} scene, median of {args.runs} runs:")
        print(f"  dialog on screen in {shown:.2f} s, at full resolution in {sharp:.2f} s")
        print(f"  worst event-loop stall while refining {stall:.0f} ms")
        window.close()


if __name__ == "__main__":
    main()
