"""The viewer's GPU path (qt/gpu_view.py): when it is chosen, and what it draws.

What it draws is checked on a real OpenGL display: an X server (Xvfb) with Mesa, driven by
gpu_check.py in a subprocess (this session's platform is offscreen, which has no OpenGL
widgets). Skipped where Xvfb or Qt's xcb platform is missing (tools/test.sh installs them
on Debian).
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from editor.pano_view import PanoView
from editor.qt import gpu_view

CHECK = Path(__file__).with_name("gpu_check.py")


def test_offscreen_draws_on_the_cpu(qtbot):
    view = PanoView()
    qtbot.addWidget(view)
    assert gpu_view.renderer() is None and not view.drawn_by_gpu


@pytest.mark.parametrize("asked, name, chosen", [
    ("auto", "NVIDIA GeForce RTX 3060/PCIe/SSE2", True),
    ("", "AMD Radeon Graphics (radeonsi, renoir, LLVM 15.0.7)", True),
    ("auto", "llvmpipe (LLVM 15.0.6, 256 bits)", False),   # software: the CPU path is faster
    ("auto", "Microsoft Basic Render Driver", False),
    ("gpu", "llvmpipe (LLVM 15.0.6, 256 bits)", True),     # asked for
    ("cpu", "NVIDIA GeForce RTX 3060/PCIe/SSE2", False),
    ("gpu", None, False),                                  # no OpenGL 3.3 context at all
])
def test_the_gpu_is_chosen_on_hardware_renderers_or_when_asked(monkeypatch, asked, name, chosen):
    monkeypatch.setenv("UNROLL_VIEWER", asked)
    monkeypatch.setattr(gpu_view, "renderer", lambda: name)
    assert gpu_view.chosen() is chosen


@pytest.fixture(scope="module")
def gl_display():
    """An X display with OpenGL (Mesa's llvmpipe), or a skip saying what is missing."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb)")
    read, write = os.pipe()
    server = subprocess.Popen([xvfb, "-displayfd", str(write), "-screen", "0", "1280x1024x24",
                               "-nolisten", "tcp"], pass_fds=(write,),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as pipe:
        number = pipe.readline().strip()
    if not number:
        server.kill()
        pytest.skip("Xvfb did not start")
    yield f":{number}"
    server.terminate()
    server.wait(10)


@pytest.mark.parametrize("scale", ["1", "2"])   # 2: a high-DPI screen, every device pixel
def test_the_gpu_draws_what_the_cpu_draws(gl_display, tmp_path, scale):
    out = tmp_path / "gpu.json"
    env = dict(os.environ, DISPLAY=gl_display, QT_QPA_PLATFORM="xcb", UNROLL_VIEWER="gpu",
               QT_SCALE_FACTOR=scale)
    run = subprocess.run([sys.executable, str(CHECK), str(out)], env=env, capture_output=True,
                         text=True, timeout=300)
    if run.returncode != 0 and "platform plugin" in run.stderr:
        pytest.skip("Qt's xcb platform does not load (its libxcb-* libraries: tools/test.sh)")
    assert run.returncode == 0, run.stderr
    seen = json.loads(out.read_text())
    assert seen["renderer"] and seen["chosen"] and seen["drawn_by_gpu"]
    assert seen["ratio"] == float(scale)
    # Every view as the CPU draws it (smooth test panorama): the seam behind, the poles,
    # a wide and a narrow field of view, an overlay. On a high-DPI screen the GPU draws
    # twice as finely (compared area-averaged), so a pole's few pixels differ more.
    for name, difference in seen["views"].items():
        assert difference["mean"] < (0.2 if scale == "1" else 0.4), (name, difference)
        assert difference["max"] <= (6 if scale == "1" else 30), (name, difference)
    held = seen["textures_after_a_new_scene"]
    assert held["all_its_own"] and 1 <= held["held"] <= 2  # the last scene's are deleted
    assert seen["hotspot_pixel"] == [255, 255, 255]  # its arrow, painted over the frame
    assert seen["flat"]["margin"] == [22, 19, 18] and seen["flat"]["inside_std"] > 20
    # A drag reaches the view through the GPU surface, and every move draws a frame.
    drag = seen["drag"]
    assert drag["yaw_turned"] > 10 and drag["pitch_turned"] > 5 and drag["gpu_frames"] >= 5
    assert seen["warnings"] == []
    # A shader that does not build: the CPU draws instead, the same frame.
    broken = seen["broken"]
    assert not broken["drawn_by_gpu"] and "did not build" in broken["failure"]
    assert broken["difference"]["max"] <= 6
