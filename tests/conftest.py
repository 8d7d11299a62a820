import os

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
    from editor import synth
    return synth.render_demo(0.0, 0.0, 256).image


@pytest.fixture
def small_world(small_demo_pano):
    """A three-scene world built through the real spawn path (classical restoration)."""
    from editor import spawn, worlds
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
    from tests.test_browser import ARGS, CHROMIUM
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()
