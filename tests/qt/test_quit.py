"""Quitting after work leaves nothing behind: no traceback from a view told of a change
after the window's widgets were deleted (a subprocess: it is the interpreter's exit)."""

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    sys.path.insert(0, {root!r})
    import numpy as np
    from PySide6.QtWidgets import QApplication
    app = QApplication([])
    from editor.ops import worlds
    from editor.qt.app import MainWindow
    from tests.qt.test_gui import ScriptedDialogs
    dialogs = ScriptedDialogs()
    w = MainWindow(dialogs=dialogs, recovery_folder=Path({folder!r}))
    w.show()
    pano = np.random.default_rng(0).integers(0, 255, (128, 256, 3), np.uint8)
    w.session.set_world(worlds.world_from_panorama(pano, "Quit", "", "test"), modified=True)
    job = w.spawner.spawn(w.world.start, 90.0, 0.35)
    deadline = time.time() + 120
    while w.jobs.active() and time.time() < deadline:
        app.processEvents()
        time.sleep(0.01)
    w.session.undo_stack.undo()    # an undo step for the stack to clear at the end
    dialogs.save_answer = "discard"
    w.close()
    print("closed", len(w.world.scenes), job.state.value)
""")


def test_quitting_after_a_spawn_prints_no_traceback(tmp_path):
    script = SCRIPT.format(root=str(ROOT), folder=str(tmp_path / "recovery"))
    for _ in range(3):   # the interpreter's teardown order varies from run to run
        run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                             timeout=300, env={**__import__("os").environ,
                                               "QT_QPA_PLATFORM": "offscreen"})
        assert run.returncode == 0 and "closed 1 finished" in run.stdout, run.stderr
        assert "Traceback" not in run.stderr and "already deleted" not in run.stderr, run.stderr
