"""`unroll grow --workers`: Ctrl+C stops every worker and keeps every finished scene."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def unroll(*args):
    return subprocess.run([sys.executable, "-m", "editor", *map(str, args)],
                          capture_output=True, text=True, env=ENV, timeout=300)


def test_ctrl_c_during_a_parallel_grow_exits_130_with_the_finished_scenes_saved(tmp_path):
    w = tmp_path / "g.world"
    assert unroll("new", w, "--demo", "--width", 256).returncode == 0
    p = subprocess.Popen([sys.executable, "-m", "editor", "grow", str(w), "--rings", "3",
                          "--backend", "classical", "--workers", "2"], env=ENV,
                         stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    seen = b""
    while b" 2/24 " not in seen:   # the bar: two scenes placed and saved
        chunk = os.read(p.stderr.fileno(), 4096)
        assert chunk, seen.decode(errors="replace")
        seen += chunk
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    err = (seen + err).decode(errors="replace")
    assert p.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    saved = json.loads(unroll("info", w, "--json").stdout)["scenes"]
    assert 3 <= len(saved) < 25
    # A rerun resumes: the rest, not again what was saved; then nothing is left.
    r = unroll("grow", w, "--rings", 3, "--backend", "classical", "--workers", 2)
    assert r.returncode == 0, r.stderr
    after = json.loads(unroll("info", w, "--json").stdout)["scenes"]
    assert after[:len(saved)] == saved and len(after) > len(saved)
    assert unroll("grow", w, "--rings", 3, "--backend", "classical").stdout.startswith("0 new")


def test_each_grown_scene_is_checked_against_its_neighbours_in_its_worker(tmp_path):
    """The depth check runs where the spawn ran (not in the one process that places), and
    names its references by the world's ids, scenes of the same grow included."""
    w = tmp_path / "g.world"
    assert unroll("new", w, "--demo", "--width", 256).returncode == 0
    r = unroll("grow", w, "--rings", 2, "--backend", "classical", "--workers", 2)
    assert r.returncode == 0, r.stderr
    scenes = json.loads(unroll("info", w, "--json").stdout)["scenes"]
    ids = {s["id"] for s in scenes}
    grown = [s for s in scenes if s["id"] != "s1"]
    assert len(grown) >= 8
    for s in grown:
        check = s["depth_check"]
        assert check["references"] and set(check["references"]) <= ids - {s["id"]}, s
        assert check["disagreement"] is not None and not s["depth_disagrees"]
    # A ring-2 scene is checked against more than its parent: its ring-1 neighbours too.
    assert any(len(s["depth_check"]["references"]) >= 2 for s in grown)
