"""The free distance around a scene (`geometry/clearance.py`): every whole degree at once
(`clearance`, what the editor's dial reads) against one direction (`obstacle_ahead`, what
a spawn checks), on the demo plaza's exact depth. Run:

    python benchmarks/bench_clearance.py [--width 2048]
"""

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
from common import machine, timeit  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor.geometry.clearance import clearance, obstacle_ahead  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=2048)
    args = ap.parse_args()
    depth = synth.render_demo(0.0, 0.0, args.width, supersample=1).depth
    print(machine())
    h, w = depth.shape
    for name, fn in (("clearance, 360 directions", lambda: clearance(depth, 0.3)),
                     ("obstacle_ahead, one direction", lambda: obstacle_ahead(depth, 270.0, 0.3))):
        median, best = timeit(fn)
        print(f"{name} at {w}×{h}: {1000 * median:.1f} ms (best {1000 * best:.1f})")


if __name__ == "__main__":
    main()
