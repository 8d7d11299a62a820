import os
import sys

import numpy as np
import pytest

import tempfile

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
# Keep the tests out of the user's settings (Open Recent) and recovery folder.
_SANDBOX = tempfile.mkdtemp(prefix="unroll-tests-")
os.environ["XDG_CONFIG_HOME"] = os.path.join(_SANDBOX, "config")
os.environ["XDG_DATA_HOME"] = os.path.join(_SANDBOX, "data")
os.environ["UNROLL_RECOVERY_DIR"] = os.path.join(_SANDBOX, "recovery")

# Property tests draw the same cases on every machine, so CI is repeatable; explore afresh
# with HYPOTHESIS_PROFILE=explore.
from hypothesis import settings  # noqa: E402

settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))


@pytest.fixture(scope="session")
def small_demo_pano():
    from editor.geometry import synth
    return synth.render_demo(0.0, 0.0, 256).image


@pytest.fixture
def small_world(small_demo_pano):
    """A three-scene world built through the real spawn path (classical restoration)."""
    from editor.ops import spawn, worlds
    world = worlds.world_from_panorama(small_demo_pano, "Test world", "a plaza", "test")
    for yaw, parent in [(0.0, "s1"), (90.0, "s1")]:
        req = spawn.SpawnRequest(parent, yaw, 0.3)
        spawn.apply_spawn(world, spawn.spawn_scene(world.scene(parent).panorama.get(), req))
    return world


def noisy_pano(h=64, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (h, 2 * h, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium driven by Playwright, one per test module (the browser tests)."""
    sync_api = pytest.importorskip("playwright.sync_api")
    from tests.browser.test_browser import ARGS, CHROMIUM
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


# -- markers by room: the folder a test lives in says what it needs -------------------------------
ROOM_MARKERS = {"browser": "browser", "e2e": "e2e"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        room = item.path.parent.name
        if room in ROOM_MARKERS:
            item.add_marker(ROOM_MARKERS[room])


# -- every test ends what it started (issue 17): threads, and Qt timers of open windows -------
import threading  # noqa: E402
import time  # noqa: E402


def _ours(thread: threading.Thread) -> bool:
    """A thread a test may have left: not one of Qt's own (Python sees those as dummies) nor
    the process-long Ctrl+C watcher."""
    return (not isinstance(thread, threading._DummyThread)  # type: ignore[attr-defined]
            and thread.name != "unroll-interrupt-watch" and thread.is_alive())


def _running_timers() -> list[str]:
    app = sys.modules.get("PySide6.QtWidgets")
    if app is None or app.QApplication.instance() is None:
        return []
    from PySide6.QtCore import QTimer
    found = []
    for widget in app.QApplication.topLevelWidgets():
        if widget.isVisible():
            found += [f"{type(widget).__name__}: {t.objectName() or 'a timer'}"
                      for t in widget.findChildren(QTimer) if t.isActive()]
    return found


def left_running(threads_before: set, grace: float = 10.0) -> str | None:
    """What a test left running (None if nothing): threads it started that do not end
    within `grace` seconds (a worker finishing its last step), timers of open windows."""
    deadline = time.monotonic() + grace

    def leftovers():
        return [t for t in threading.enumerate() if t not in threads_before and _ours(t)]
    while leftovers() and time.monotonic() < deadline:
        time.sleep(0.05)
    if left := leftovers():
        return f"the test left threads running: {sorted(t.name for t in left)}"
    if timers := _running_timers():
        return f"the test left windows open with timers running: {timers}"
    return None


@pytest.fixture(autouse=True)
def ends_what_it_starts():
    threads_before = set(threading.enumerate())
    yield
    if problem := left_running(threads_before):
        pytest.fail(problem)
