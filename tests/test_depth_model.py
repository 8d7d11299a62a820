"""Depth from a model: contracts, and the tiled panorama mode checked with an oracle model
built in the test (its "disparity" is read off an image that encodes the true depth)."""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper  # noqa: E402

from editor import synth  # noqa: E402
from editor.depth_model import (MEAN, STD, VIEW_FOV, DepthModelError,  # noqa: E402
                                estimate_depth, load_depth_model)

ROOT = Path(__file__).resolve().parent.parent
SIZE = 64
SCALE, SHIFT = 2.0, 0.05   # the oracle's own unknown affine, as real models have


def oracle_model(path, input_name="pixel_values", output_name="predicted_depth",
                 out_rank=3):
    """x = un-normalised red channel = 0.3 / ray distance; planar disparity = x / cos(off
    axis); out = SCALE · disparity + SHIFT."""
    t = math.tan(math.radians(VIEW_FOV) / 2)
    c = (np.arange(SIZE) + 0.5 - SIZE / 2) / (SIZE / 2) * t
    cos = 1 / np.sqrt(1 + c[None, :] ** 2 + c[:, None] ** 2)
    inits = [helper.make_tensor("std", TensorProto.FLOAT, [1], [float(STD[0])]),
             helper.make_tensor("mean", TensorProto.FLOAT, [1], [float(MEAN[0])]),
             helper.make_tensor("inv_cos", TensorProto.FLOAT, [1, 1, SIZE, SIZE],
                                (1 / cos).astype(np.float32).ravel().tolist()),
             helper.make_tensor("scale", TensorProto.FLOAT, [1], [SCALE]),
             helper.make_tensor("shift", TensorProto.FLOAT, [1], [SHIFT]),
             helper.make_tensor("starts", TensorProto.INT64, [1], [0]),
             helper.make_tensor("ends", TensorProto.INT64, [1], [1]),
             helper.make_tensor("axes", TensorProto.INT64, [1], [1]),
             helper.make_tensor("shape", TensorProto.INT64, [out_rank],
                                [1, SIZE, SIZE] if out_rank == 3 else [1, 1, SIZE, SIZE])]
    nodes = [helper.make_node("Slice", [input_name, "starts", "ends", "axes"], ["red"]),
             helper.make_node("Mul", ["red", "std"], ["a"]),
             helper.make_node("Add", ["a", "mean"], ["x"]),
             helper.make_node("Mul", ["x", "inv_cos"], ["disp"]),
             helper.make_node("Mul", ["disp", "scale"], ["b"]),
             helper.make_node("Add", ["b", "shift"], ["c"]),
             helper.make_node("Reshape", ["c", "shape"], [output_name])]
    graph = helper.make_graph(
        nodes, "oracle", [helper.make_tensor_value_info(input_name, TensorProto.FLOAT,
                                                        [1, 3, SIZE, SIZE])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, None)], inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), path)
    return path


@pytest.fixture(scope="module")
def scene():
    render = synth.render_demo(0.0, 0.0, 256)
    code = np.clip(np.rint(255 * np.clip(0.3 / render.depth, 0, 1)), 0, 255).astype(np.uint8)
    return render.depth, np.repeat(code[:, :, None], 3, axis=2)


@pytest.mark.parametrize("names", [("pixel_values", "predicted_depth", 3),
                                   ("image", "depth", 4)])
def test_tiles_merge_into_the_true_depth(tmp_path, scene, names):
    truth, encoded = scene
    model = load_depth_model(oracle_model(tmp_path / "m.onnx", *names))
    assert model.size == (SIZE, SIZE) and "CPU" in model.describe()
    steps = []
    depth = estimate_depth(model, encoded, 0.3, lambda d, t: steps.append((d, t)))
    assert steps[-1] == (13, 13) and depth.shape == truth.shape
    near = np.isfinite(truth) & (truth < 3.0)  # where 8 bits of 0.3/r still resolve depth
    rel = np.abs(depth[near] / truth[near] - 1)
    assert np.median(rel) < 0.03 and np.percentile(rel, 90) < 0.10
    assert np.isinf(depth[np.isinf(truth)]).mean() > 0.95  # sky is infinity
    # No seam at the wrap-around: the first and last columns agree as neighbours do.
    seam = np.abs(np.log(depth[near[:, 0] & near[:, -1], 0] /
                         depth[near[:, 0] & near[:, -1], -1]))
    assert np.median(seam) < 0.03


def test_a_model_of_the_wrong_shape_is_refused_by_name(tmp_path):
    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])], "bad",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 8, 8])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 8, 8])])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]),
              tmp_path / "bad.onnx")
    with pytest.raises(DepthModelError, match=r"bad.onnx: not a depth model.*found.*'x'"):
        load_depth_model(tmp_path / "bad.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    with pytest.raises(DepthModelError, match="junk.onnx"):
        load_depth_model(tmp_path / "junk.onnx")


def test_unroll_depth_writes_the_estimate(tmp_path, scene):
    import cv2
    truth, encoded = scene
    cv2.imwrite(str(tmp_path / "p.png"), encoded)
    model = oracle_model(tmp_path / "m.onnx")
    r = subprocess.run([sys.executable, "-m", "editor", "depth", str(tmp_path / "p.png"),
                        str(tmp_path / "d.npy"), "--model", str(model)], capture_output=True,
                       text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert r.returncode == 0, r.stderr
    depth = np.load(tmp_path / "d.npy")
    near = np.isfinite(truth) & (truth < 3.0)
    assert np.median(np.abs(depth[near] / truth[near] - 1)) < 0.03
    bad = subprocess.run([sys.executable, "-m", "editor", "depth", str(tmp_path / "p.png"),
                          str(tmp_path / "e.npy"), "--model", str(tmp_path / "p.png")],
                         capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert bad.returncode == 1 and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "e.npy").exists()
