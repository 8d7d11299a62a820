"""Run by test_gpu_view.py on a display with OpenGL (Xvfb, Mesa): draws PanoViews on the
GPU and on the CPU and writes what it saw to the JSON file named by argv[1].

A script, not a test: a QApplication's platform is fixed when it is made, and the test
session's is offscreen (no OpenGL widgets).
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np
from PySide6.QtCore import QPoint, Qt, qInstallMessageHandler
from PySide6.QtGui import QImage
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QApplication

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from editor.pano_view import PanoView  # noqa: E402
from editor.qt import gpu_view  # noqa: E402
from editor.world.model import Hotspot  # noqa: E402

messages: list[str] = []
qInstallMessageHandler(lambda kind, context, text: messages.append(text))
app = QApplication([])


def panorama(width=1024):
    """Smooth colour (so a sub-pixel difference in where a ray lands costs little), with
    a hue that turns once round the longitude and a ramp from pole to pole."""
    h = width // 2
    yaw, pitch = np.meshgrid(np.linspace(0, 2 * np.pi, width, endpoint=False),
                             np.linspace(0, 1, h))
    rng = np.random.default_rng(0)
    noise = cv2.GaussianBlur(rng.random((h, width)).astype(np.float32), (0, 0), 6)
    b = 127 + 100 * np.cos(yaw) * (1 - pitch) + 400 * (noise - noise.mean())
    g = 127 + 100 * np.sin(yaw) + 300 * (noise - noise.mean())
    r = 255 * pitch
    return np.clip(np.dstack([b, g, r]), 0, 255).astype(np.uint8)


def grabbed(view) -> np.ndarray:
    image = view.grab().toImage().convertToFormat(QImage.Format_RGB888)
    rows = np.frombuffer(image.constBits(), np.uint8).reshape(image.height(),
                                                              image.bytesPerLine())
    # A copy: the rows are the image's memory, freed with it.
    return rows[:, :image.width() * 3].reshape(image.height(), image.width(), 3)[..., ::-1].copy()


def difference(view) -> dict:
    """GPU grab against the CPU's render_frame, the compass's corner left out."""
    a, b = grabbed(view), view.render_frame()
    if a.shape != b.shape:   # a high-DPI screen: the GPU draws every device pixel
        a = cv2.resize(a, b.shape[1::-1], interpolation=cv2.INTER_AREA)
    a, b = a.astype(int), b.astype(int)
    d = np.abs(a - b)
    d[:80, -80:] = 0
    return {"mean": float(d.mean()), "p99": float(np.percentile(d, 99)),
            "max": int(d.max())}


def shown(view) -> PanoView:
    view.resize(640, 360)
    view.show()
    QTest.qWaitForWindowExposed(view)
    app.processEvents()
    return view


out: dict = {"renderer": gpu_view.renderer(), "chosen": gpu_view.chosen(),
             "ratio": app.devicePixelRatio()}
view = shown(PanoView())
view.set_panorama(panorama(), hotspots=[Hotspot("b", 90.0, -30.0, "East")])
out["drawn_by_gpu"] = view.drawn_by_gpu
views = {"ahead": (0.0, 10.0, 90.0), "seam behind": (179.0, -20.0, 90.0),
         "near the zenith": (45.0, 85.0, 90.0), "nadir, wide": (-120.0, -89.0, 120.0),
         "narrow": (30.0, 30.0, 40.0)}
out["views"] = {}
for name, (yaw, pitch, hfov) in views.items():
    view.set_view(yaw, pitch, hfov)
    out["views"][name] = difference(view)
view.set_view(20.0, -10.0, 90.0)
view.set_overlays(grid=True)
out["views"]["grid overlay"] = difference(view)
view.set_overlays(grid=False)
# Another scene: the textures held are only its levels (the last one's are deleted).
view.set_panorama(panorama(512))
view.set_view(10.0, 0.0, 90.0)
view.grab()
out["textures_after_a_new_scene"] = {"held": len(view._gpu._textures),
                                     "all_its_own": all(any(level is a for a in view.shown_levels())
                                                        for level, _ in view._gpu._textures.values())}
view.set_panorama(panorama(), hotspots=[Hotspot("b", 90.0, -30.0, "East")])
# The hotspot is drawn over the GPU's frame where the CPU's painting draws it.
view.set_view(90.0, -20.0, 90.0)
point = view.project(90.0, -30.0)
ratio = view.devicePixelRatioF()
pixel = grabbed(view)[int(point.y() * ratio), int(point.x() * ratio)]
out["hotspot_pixel"] = [int(c) for c in pixel]
# The flat view is the CPU's painting, inside the GPU surface.
view.set_flat(True)
flat = grabbed(view)
view.set_flat(False)
out["flat"] = {"margin": [int(c) for c in flat[int(5 * ratio), int(320 * ratio)]],  # above
               "inside_std": float(flat[int(40 * ratio):int(320 * ratio)].std())}  # the image
# A drag goes through the GPU surface to the view, and each move is a GPU frame.
frames = view._gpu.frames
yaw0, pitch0 = view.yaw, view.pitch
QTest.mousePress(view, Qt.LeftButton, Qt.NoModifier, QPoint(320, 180))
for step in range(1, 11):
    QTest.mouseMove(view, QPoint(320 - 12 * step, 180 + 8 * step))
    app.processEvents()
QTest.mouseRelease(view, Qt.LeftButton, Qt.NoModifier, QPoint(200, 260))
app.processEvents()
out["drag"] = {"yaw_turned": view.yaw - yaw0, "pitch_turned": view.pitch - pitch0,
               "gpu_frames": view._gpu.frames - frames}
view.close()
out["warnings"] = list(messages)
messages.clear()

# A shader that does not build hands the view back to the CPU, which then draws it.
gpu_view.FRAGMENT = gpu_view.FRAGMENT.replace("colour = vec4(c, 1.0);", "colour = nonsense;")
broken = shown(PanoView())
broken.set_panorama(panorama(512))
app.processEvents()
app.processEvents()
out["broken"] = {"drawn_by_gpu": broken.drawn_by_gpu, "failure": broken.gpu_failure,
                 "difference": difference(broken)}
broken.close()
view.deleteLater()
broken.deleteLater()
app.processEvents()
Path(sys.argv[1]).write_text(json.dumps(out, indent=1))
