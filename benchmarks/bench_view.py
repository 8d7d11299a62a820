"""Viewer frame time: a 1280×720 view of a 4096×2048 panorama vs py360convert.e2p.

The viewer's path is what PanoView does: the panorama made opaque BGRA once (its mip
levels are, when a scene is shown), then each frame a ViewSampler (interpolated maps, a
new pitch from a coarse trace; arrays reused). `perspective_view(…, interpolated=True)`
on the BGR panorama, the same maps into fresh arrays, is timed too, and with PySide6 the
whole repaint of a 1280×720 PanoView (frame, QImage, painting; offscreen).

Run: QT_QPA_PLATFORM=offscreen python benchmarks/bench_view.py   (needs py360convert)
     python benchmarks/bench_view.py --gpu   the GPU path (qt/gpu_view.py) on $DISPLAY, or
     on an Xvfb it starts (Mesa's software renderer there: why software GL is not chosen)
"""

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, timeit  # noqa: E402
from editor.geometry.perspective import ViewSampler, opaque_bgra  # noqa: E402
from editor.warp import perspective_view  # noqa: E402


def drags(render):
    """Median ms a frame of `render(yaw, pitch)` turning, tilting, and both (a diagonal
    drag: new yaw and pitch, now and then near the zenith)."""
    state = {"yaw": 0.0, "pitch": 10.0}

    def turn():  # dragging sideways: yaw changes, pitch stays
        state["yaw"] += 1.7
        render(state["yaw"], 10.0)

    def tilt():  # dragging up/down: a new pitch every frame
        state["pitch"] = (state["pitch"] + 0.7) % 60
        render(30.0, state["pitch"])

    def tilt_and_turn():
        state["yaw"] += 1.3
        state["pitch"] = (state["pitch"] + 1.9) % 170 - 85
        render(state["yaw"], state["pitch"])

    return [timeit(fn, repeat=n, warmup=3)[0] * 1000
            for fn, n in ((turn, 30), (tilt, 30), (tilt_and_turn, 60))]


def mouse_drag(view, frames: int = 60) -> float:
    """Median ms a frame of a diagonal mouse drag across `view`, through Qt's events: the
    yaw turns 1.3° and the pitch 1.9° a move, swept between −85 and 85° and back."""
    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtTest import QTest
    deg = view.hfov / view.width()
    x, y = view.width() / 2, view.height() / 2
    QTest.mousePress(view, Qt.LeftButton, Qt.NoModifier, QPoint(int(x), int(y)))
    pitch, step, times = view.pitch, 1.9, []
    for _ in range(frames + 3):
        if abs(pitch + step) > 85:
            step = -step
        pitch += step
        x, y = x - 1.3 / deg, y + step / deg
        t = time.perf_counter()
        QTest.mouseMove(view, QPoint(round(x), round(y)))
        view.repaint()
        times.append(time.perf_counter() - t)
    QTest.mouseRelease(view, Qt.LeftButton, Qt.NoModifier, QPoint(round(x), round(y)))
    return float(np.median(times[3:])) * 1000


def widget_drags(pano):
    """drags() of a whole PanoView repaint and a mouse drag's (its frames at DRAG_SCALE),
    or None without PySide6."""
    try:
        import os
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
        from PySide6.QtWidgets import QApplication
        from editor.pano_view import PanoView
    except ImportError:
        return None
    app = QApplication.instance() or QApplication([])
    view = PanoView()
    view.resize(1280, 720)
    view.set_panorama(pano)
    view.show()
    app.processEvents()

    def render(yaw, pitch):
        view.set_view(yaw, pitch, 90.0)
        view.repaint()

    figures = drags(render)
    view.set_view(0.0, 0.0, 90.0)
    figures.append(mouse_drag(view))
    view.close()
    return figures


def gpu_drags():
    """drags() of the GPU path in this process (QT_QPA_PLATFORM=xcb, UNROLL_VIEWER=gpu):
    each frame a GPU surface repaint and glFinish, so the GPU's work is in it."""
    from PySide6.QtWidgets import QApplication
    from editor.pano_view import PanoView
    from editor.qt import gpu_view
    app = QApplication.instance() or QApplication([])
    view = PanoView()
    view.resize(1280, 720)
    view.set_panorama(np.random.default_rng(0).integers(0, 256, (2048, 4096, 3), np.uint8))
    view.show()
    app.processEvents()
    if not view.drawn_by_gpu:
        raise SystemExit(f"no GPU path here: {view.gpu_failure or gpu_view.renderer()}")
    surface = view._gpu

    def render(yaw, pitch):
        view.set_view(yaw, pitch, 90.0)
        surface.repaint()
        surface.makeCurrent()
        surface.context().functions().glFinish()
        surface.doneCurrent()

    figures = drags(render)
    print(f"  PanoView 1280×720 on the GPU ({gpu_view.renderer()}), a repaint and glFinish"
          f"  {figures[0]:6.2f} / {figures[1]:6.2f} / {figures[2]:6.2f}")


def run_gpu() -> None:
    """gpu_drags() in a child process on $DISPLAY or on an Xvfb started for it."""
    import shutil
    import subprocess
    server, display = None, os.environ.get("DISPLAY")
    if not display:
        if shutil.which("Xvfb") is None:
            raise SystemExit("--gpu needs a display ($DISPLAY) or Xvfb")
        read, write = os.pipe()
        server = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0",
                                   "1920x1080x24", "-nolisten", "tcp"], pass_fds=(write,),
                                  stderr=subprocess.DEVNULL)
        os.close(write)
        with os.fdopen(read) as pipe:
            display = ":" + pipe.readline().strip()
    try:
        env = dict(os.environ, DISPLAY=display, QT_QPA_PLATFORM="xcb", UNROLL_VIEWER="gpu")
        print(f"perspective view 1280×720 of 4096×2048, hfov 90° — {machine()}")
        print("  ms a frame: turning / tilting / tilting and turning")
        subprocess.run([sys.executable, __file__, "--gpu-child"], env=env, check=True)
    finally:
        if server is not None:
            server.terminate()


def main():
    if "--gpu" in sys.argv:
        return run_gpu()
    if "--gpu-child" in sys.argv:
        return gpu_drags()
    load = os.getloadavg()[0]
    rng = np.random.default_rng(0)
    pano = rng.integers(0, 256, (2048, 4096, 3), dtype=np.uint8)
    t = time.perf_counter()
    opaque = opaque_bgra(pano)
    made = (time.perf_counter() - t) * 1000
    sampler = ViewSampler()
    ours = drags(lambda yaw, pitch: sampler.view(opaque, yaw, pitch, 90.0, 1280, 720))
    func = drags(lambda yaw, pitch: perspective_view(pano, yaw, pitch, 90.0, 1280, 720,
                                                     interpolated=True))
    widget = widget_drags(pano)
    print(f"perspective view 1280×720 of 4096×2048, hfov 90° — {machine()}")
    print(f"  ms a frame: turning / tilting / tilting and turning (load average "
          f"{load:.1f} before, {os.getloadavg()[0]:.1f} now)")
    print(f"  the viewer's path (ViewSampler, BGRA made once in {made:.0f} ms)"
          f"  {ours[0]:6.2f} / {ours[1]:6.2f} / {ours[2]:6.2f}")
    print(f"  perspective_view(interpolated=True), BGR, fresh arrays"
          f"  {func[0]:6.2f} / {func[1]:6.2f} / {func[2]:6.2f}")
    if widget is not None:
        print(f"  PanoView 1280×720, the whole repaint (offscreen)"
              f"        {widget[0]:6.2f} / {widget[1]:6.2f} / {widget[2]:6.2f}")
        print(f"  PanoView 1280×720, a diagonal mouse drag (frames at half size, the full "
              f"one when it stops)  {widget[3]:6.2f}")
    ours_turn, ours_tilt, ours_diag = ours
    try:
        import py360convert
    except ImportError:
        print("  py360convert not installed: pip install py360convert for the reference")
        return
    # py360convert: u_deg positive is to the left, v_deg up; fov as (h, v) degrees. Every
    # frame of a drag is a new view, so the reference turns too (its grid cache only helps
    # an identical view, reported separately).
    ref_state = {"yaw": 0.0}

    def ref_turn():
        ref_state["yaw"] += 1.7
        py360convert.e2p(pano, (90, 58.7), -ref_state["yaw"], 10.0, (720, 1280))

    ref = timeit(ref_turn, repeat=5)[0]
    ref_state["pitch"] = 0.0

    def ref_tilt_and_turn():
        ref_state["yaw"] += 1.3
        ref_state["pitch"] = (ref_state["pitch"] + 1.9) % 170 - 85
        py360convert.e2p(pano, (90, 58.7), -ref_state["yaw"], ref_state["pitch"], (720, 1280))

    ref_diag = timeit(ref_tilt_and_turn, repeat=5)[0]
    same = timeit(lambda: py360convert.e2p(pano, (90, 58.7), -30.0, 10.0, (720, 1280)),
                  repeat=5)[0]
    print(f"  py360convert.e2p, turning               {ref * 1000:7.2f} ms/frame")
    print(f"  py360convert.e2p, the same view again   {same * 1000:7.2f} ms/frame")
    print(f"  py360convert.e2p, tilting and turning   {ref_diag * 1000:7.2f} ms/frame")
    print(f"  the viewer's path: turning {ref * 1000 / ours_turn:.0f}× faster, tilting "
          f"{ref * 1000 / ours_tilt:.0f}× faster than e2p turning; tilting and turning "
          f"{ref_diag * 1000 / ours_diag:.0f}× faster than e2p doing the same (target ≥ 10×, "
          f"< 16 ms/frame; load average {os.getloadavg()[0]:.1f} now)")


if __name__ == "__main__":
    main()
