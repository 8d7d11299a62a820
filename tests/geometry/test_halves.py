"""Silhouettes along the depth edge (`mesh.kept_halves`): a cut quad with one corner across
the jump keeps the triangle of the other three, in the glb and in the web viewer alike."""

import json
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from editor.base.paths import resource
from editor.geometry import mesh, synth
from editor.tours import web_depth

NEAR, FAR = 1.0, 3.0


def diagonal(rows=32):
    """A near surface left of a diagonal (row + column < rows), far behind it."""
    i, j = np.mgrid[:rows, :2 * rows]
    return np.where(i + j < rows, NEAR, FAR).astype(np.float32)


def test_a_diagonal_silhouette_keeps_the_near_triangle_of_each_quad_it_crosses():
    depth = diagonal()
    halves = mesh.kept_halves(depth)
    keep, _ = mesh.surface_quads(depth)
    near = depth < 2
    a, b, c, d = near[:-1, :-1], near[:-1, 1:], near[1:, :-1], near[1:, 1:]
    # The staircase's steps the depth test cuts (the quads not across the seam).
    three_near = a & b & c & ~d & ~keep[:, :-1]
    assert three_near.sum() > 20
    assert set(np.unique(halves[:, :-1][three_near])) == {1}   # a c b: the near three
    assert not np.any(halves[keep])                                   # only cut quads
    # Every kept triangle has its three corners on one side of the jump.
    for code, order in mesh.HALVES.items():
        i, j = np.nonzero(halves == code)
        corner = [(i, j), (i, (j + 1) % depth.shape[1]), (i + 1, j),
                  (i + 1, (j + 1) % depth.shape[1])]
        values = np.stack([depth[corner[k]] for k in order])
        assert np.all(values.max(axis=0) == values.min(axis=0)), code


def test_the_glb_mesh_has_the_triangles_along_the_edge():
    render = synth.render_demo(0.0, 0.0, 512)
    grid = mesh.Grid.sample(render.depth, 256).depth
    halves = mesh.kept_halves(grid)
    kept, fill = mesh.surface_quads(grid)
    assert (halves > 0).sum() > 50
    surface = mesh.scene_mesh(render.depth, 10**6)          # the 256-row grid
    assert len(surface.faces) == 2 * kept.sum() + 2 * fill.sum() + (halves > 0).sum()
    assert not surface.filled[-int((halves > 0).sum()):].any()


@pytest.mark.skipif(shutil.which("node") is None, reason="needs node")
def test_the_web_viewer_builds_the_same_surface_from_the_bundles_png(tmp_path):
    render = synth.render_demo(0.0, 0.0, 512)
    png = web_depth.encode(render.depth, 256)
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    rgba = np.dstack([bgr[..., ::-1], np.full(bgr.shape[:2], 255, np.uint8)])
    (tmp_path / "grid.json").write_text(json.dumps({
        "rgba": rgba.ravel().tolist(), "width": bgr.shape[1], "height": bgr.shape[0],
        "coding": web_depth.encoding()}))
    script = f"""
      global.window = {{}};
      require({json.dumps(str(resource("web/unroll-geometry.js")))});
      const g = JSON.parse(require("fs").readFileSync({json.dumps(str(tmp_path / "grid.json"))}));
      const grid = window.Unroll.geometry.depthGrid(g.rgba, g.width, g.height, g.coding);
      const m = window.Unroll.geometry.surfaceMesh(grid);
      console.log(JSON.stringify({{surface: m.surface / 3,
                                   halves: Array.from(grid.half).filter(h => h).length}}));
    """
    out = json.loads(subprocess.run(["node", "-e", script], capture_output=True, text=True,
                                    check=True).stdout)
    grid = mesh.Grid.sample(render.depth, 128).depth
    keep, _ = mesh.surface_quads(grid)
    halves = mesh.kept_halves(grid)
    assert out["halves"] == int((halves > 0).sum()) > 10
    assert out["surface"] == 2 * int(keep.sum()) + int((halves > 0).sum())
