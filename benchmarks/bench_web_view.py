"""The web tour's free viewpoint between scenes (issue 20): the demo world grown two rings
(bench_world_3d's world), its web tour opened in headless Chromium (Debian's `chromium`,
driven by Playwright, as the browser tests do) at 3 points between scenes through the
nearest scene's depth, against the demo's true view there: mean absolute grey-level error
(800×500, hfov 90°), and the plain panorama of that scene for scale.

    python benchmarks/bench_web_view.py [--width 1024] [--seed 0]
"""

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
from bench_world_3d import grown_world  # noqa: E402
from common import machine  # noqa: E402
from editor import tours  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor.geometry.perspective import perspective_view  # noqa: E402
from editor.world import document  # noqa: E402

POINTS = (((0.2, 0.05), 20.0, -8.0), ((0.2, 0.2), 110.0, -8.0), ((-0.2, 0.55), 250.0, -8.0))
VIEW = (800, 500)


def grey(image):
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float64)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright
    from tests.browser.test_browser import ARGS, CHROMIUM, Page

    world, _ = document.open_world(grown_world(args.seed, args.width, 0.4))
    print(f"web tour free viewpoints, demo world grown 2 rings ({args.width} px) — {machine()}")
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        tour = tours.export_world(world, Path(tmp) / "tour", "web")
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        errors = []
        for at, yaw, pitch in POINTS:
            scene = min(world.scenes.values(),
                        key=lambda s: np.hypot(s.position[0] - at[0], s.position[1] - at[1]))
            link = f"#scene={scene.id}&at={at[0]},{at[1]}&yaw={yaw}&pitch={pitch}&hfov=90&ui=0"
            page = Page(browser, (tour / "index.html").as_uri() + link)
            try:
                page.page.wait_for_function("document.body.dataset.ready === '1' && "
                                            "UnrollViewer.state().settled", timeout=60000)
                neighbours = page.page.evaluate("UnrollViewer.state().neighbours") or 0
                shot = page.screenshot()
            finally:
                page.close()
            truth = perspective_view(synth.render_demo(at[0], at[1], args.width,
                                                       seed=args.seed).image,
                                     yaw, pitch, 90.0, *VIEW)
            plain = perspective_view(scene.panorama.get(), yaw, pitch, 90.0, *VIEW)
            ours = float(np.abs(grey(shot) - grey(truth)).mean())
            errors.append(ours)
            print(f"  at ({at[0]:+.2f}, {at[1]:+.2f}) through {scene.id} ({neighbours} "
                  f"neighbours drawn): mean abs error {ours:.2f} grey levels (the plain "
                  f"panorama {np.abs(grey(plain) - grey(truth)).mean():.2f})")
        browser.close()
    print(f"  mean of the 3: {np.mean(errors):.2f}")


if __name__ == "__main__":
    main()
