"""The learned backend: contracts, checksum, tiling, wrap-around, LaMa, cancellation."""

import hashlib
import json
import threading
import time

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto as T  # noqa: E402
from onnx import helper as h  # noqa: E402
from onnx import numpy_helper as nh  # noqa: E402

from editor.restoration import restore  # noqa: E402
from editor import restore_onnx, warp  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor.restoration.restore import Cancelled, RestoreSettings  # noqa: E402
from editor.restore_onnx import ModelContractError  # noqa: E402


def save(graph, path):
    model = h.make_model(graph, opset_imports=[h.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def ours(path, brighten=0.1, inputs=4, in_holes=0.5):
    """Our contract (v1 with 4 inputs, v2 with 5): restored = clip(BGR + brighten
    [+ in_holes·mask]), via Slice."""
    nodes = [h.make_node("Slice", ["image", "s0", "s3", "ax"], ["bgr"]),
             h.make_node("Add", ["bgr", "b"], ["lift"]),
             h.make_node("Clip", ["lift", "lo", "hi"], ["restored"])]
    if inputs == 5:
        nodes[2:2] = [h.make_node("Slice", ["image", "s4", "s5", "ax"], ["mask"]),
                      h.make_node("Mul", ["mask", "k"], ["fill"]),
                      h.make_node("Add", ["lift", "fill"], ["lift2"])]
        nodes[-1] = h.make_node("Clip", ["lift2", "lo", "hi"], ["restored"])
    g = h.make_graph(
        nodes, "ours", [h.make_tensor_value_info("image", T.FLOAT, [1, inputs, "h", "w"])],
        [h.make_tensor_value_info("restored", T.FLOAT, [1, 3, "h", "w"])],
        [nh.from_array(np.array([0], np.int64), "s0"), nh.from_array(np.array([3], np.int64), "s3"),
         nh.from_array(np.array([4], np.int64), "s4"), nh.from_array(np.array([5], np.int64), "s5"),
         nh.from_array(np.array([1], np.int64), "ax"),
         nh.from_array(np.array(brighten, np.float32), "b"),
         nh.from_array(np.array(in_holes, np.float32), "k"),
         nh.from_array(np.array(0, np.float32), "lo"), nh.from_array(np.array(1, np.float32), "hi")])
    return save(g, path)


def lama(path):
    g = h.make_graph(
        [h.make_node("Mul", ["image", "k"], ["scaled"]),
         h.make_node("Sub", ["scaled", "mask"], ["output"])],
        "lama", [h.make_tensor_value_info("image", T.FLOAT, [1, 3, 512, 512]),
                 h.make_tensor_value_info("mask", T.FLOAT, [1, 1, 512, 512])],
        [h.make_tensor_value_info("output", T.FLOAT, [1, 3, 512, 512])],
        [nh.from_array(np.array(255.0, np.float32), "k")])
    return save(g, path)


def slow(path, n=400):
    """Our contract, but the output waits for hundreds of large matmuls: a long run."""
    nodes = [h.make_node("Slice", ["image", "s0", "s3", "ax"], ["bgr"]),
             h.make_node("ReduceMean", ["image"], ["mean"], keepdims=0),
             h.make_node("Mul", ["mean", "zero"], ["nothing"]),
             h.make_node("Add", ["big", "nothing"], ["m0"])]  # depends on the input: no folding
    prev = "m0"
    for i in range(n):
        nodes.append(h.make_node("MatMul", [prev, "big"], [f"m{i + 1}"]))
        prev = f"m{i + 1}"
    nodes += [h.make_node("ReduceMean", [prev], ["chain"], keepdims=0),
              h.make_node("Mul", ["chain", "zero"], ["none"]),
              h.make_node("Add", ["bgr", "none"], ["restored"])]
    g = h.make_graph(nodes, "slow", [h.make_tensor_value_info("image", T.FLOAT, [1, 4, "h", "w"])],
                     [h.make_tensor_value_info("restored", T.FLOAT, [1, 3, "h", "w"])],
                     [nh.from_array(np.array([0], np.int64), "s0"),
                      nh.from_array(np.array([3], np.int64), "s3"),
                      nh.from_array(np.array([1], np.int64), "ax"),
                      nh.from_array(np.array(0.0, np.float32), "zero"),
                      nh.from_array(np.eye(512, dtype=np.float32), "big")])
    return save(g, path)


@pytest.fixture(scope="module")
def pair():
    img = synth.render_demo(0, 0, 256).image
    return warp.warp_panorama(img, 0.0, 0.5), warp.stretch_map(img.shape, 0.0, 0.5)


def test_our_contract_tiles_composite_and_wrap(tmp_path, pair):
    distorted, stretch = pair
    model = restore_onnx.load_model(ours(tmp_path / "m.onnx"))  # v1 (no mask) still loads
    assert model.contract == restore_onnx.LEARNED_CONTRACT_V1 and "CPU" in model.describe()
    out = restore_onnx.restore_learned(model, distorted, stretch)
    assert out.shape == distorted.shape
    untouched = restore_onnx.composite_weight(stretch) == 0
    assert np.array_equal(out[untouched], distorted[untouched])
    full = restore_onnx.composite_weight(stretch) == 1
    assert (out[full].astype(int) - distorted[full] >= 20).mean() > 0.9  # brightened by ~25
    # The seam is processed like any other column.
    assert np.abs(out[:, 0].astype(int) - out[:, -1]).mean() < \
        2 * np.abs(np.diff(out.astype(int), axis=1)).mean() + 1


def test_v2_contract_takes_the_hole_mask_and_fills_the_holes(tmp_path, pair):
    distorted, stretch = pair
    model = restore_onnx.load_model(ours(tmp_path / "v2.onnx", brighten=0.0, inputs=5))
    assert model.contract == restore_onnx.LEARNED_CONTRACT == "unroll-restorer-v2"
    plain = restore_onnx.restore_learned(model, distorted, stretch)  # no holes: a zero mask
    assert np.array_equal(plain, distorted)
    holes = np.zeros(stretch.shape, bool)
    holes[100:110, 20:60] = True               # where the stretch map says nothing was lost
    holes[60:70, :8] = holes[60:70, -8:] = True  # across the seam
    assert (restore_onnx.composite_weight(stretch)[holes] == 0).mean() > 0.5
    out = restore_onnx.restore_learned(model, distorted, stretch, holes=holes)
    want = np.minimum(distorted[holes].astype(int) + 128, 255)
    assert np.abs(out[holes].astype(int) - want).max() <= 1   # the output, fully, in holes
    assert np.array_equal(out[~holes], distorted[~holes])
    # The v1 model given holes uses its output there too, without the mask as an input.
    v1 = restore_onnx.load_model(ours(tmp_path / "v1.onnx"))
    out1 = restore_onnx.restore_learned(v1, distorted, stretch, holes=holes)
    assert (out1[holes].astype(int) - distorted[holes] >= 20).mean() > 0.9
    # Through the backend, as spawn calls it.
    via = restore.get_restorer("learned").restore(
        distorted, stretch, RestoreSettings(model=str(tmp_path / "v2.onnx")), holes=holes)
    assert np.array_equal(via, out)


def test_tiles_agree_with_a_single_run(tmp_path, pair, monkeypatch):
    distorted, stretch = pair
    model = restore_onnx.load_model(ours(tmp_path / "m.onnx"))
    banded = restore_onnx.restore_learned(model, distorted, stretch)
    monkeypatch.setattr(restore_onnx, "TILE_ROWS", 10_000)
    whole = restore_onnx.restore_learned(model, distorted, stretch)
    assert np.array_equal(banded, whole)


def test_checksum_is_verified(tmp_path):
    path = ours(tmp_path / "m.onnx")
    meta = tmp_path / "m.onnx.json"
    meta.write_text(json.dumps({"sha256": hashlib.sha256(path.read_bytes()).hexdigest()}))
    assert restore_onnx.load_model(path).contract == restore_onnx.LEARNED_CONTRACT_V1
    meta.write_text(json.dumps({"sha256": "0" * 64}))
    restore_onnx._load_cached.cache_clear()
    with pytest.raises(ModelContractError, match="SHA-256"):
        restore_onnx.load_model(path)


def test_wrong_model_names_the_contracts(tmp_path):
    g = h.make_graph([h.make_node("Identity", ["x"], ["y"])], "other",
                     [h.make_tensor_value_info("x", T.FLOAT, [1, 7])],
                     [h.make_tensor_value_info("y", T.FLOAT, [1, 7])])
    with pytest.raises(ModelContractError) as err:
        restore_onnx.load_model(save(g, tmp_path / "other.onnx"))
    assert "x [1, 7]" in str(err.value) and "Expected" in str(err.value) and "LaMa" in str(err.value)
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ModelContractError, match="cannot load"):
        restore_onnx.load_model(tmp_path / "junk.onnx")
    with pytest.raises(ModelContractError, match="no such model"):
        restore_onnx.load_model(tmp_path / "missing.onnx")


def test_lama_contract(tmp_path, pair):
    distorted, stretch = pair
    model = restore_onnx.load_model(lama(tmp_path / "lama.onnx"))
    assert model.contract == restore_onnx.LAMA_CONTRACT
    out = restore_onnx.LearnedRestorer().restore(distorted, stretch,
                                                 RestoreSettings(model=str(model.path)))
    untouched = restore.missing_detail(stretch) == 0
    assert np.array_equal(out[untouched], distorted[untouched])
    hole = restore.missing_detail(stretch) > 0.9
    # The toy model darkens holes by 1 level (mask subtracted): visible where lost only.
    assert (distorted[hole].astype(int) - out[hole]).mean() > 0.3


def test_cancel_inside_a_long_run_through_terminate(tmp_path, pair):
    distorted, stretch = pair
    model = restore_onnx.load_model(slow(tmp_path / "slow.onnx"))
    flag = threading.Event()
    threading.Timer(0.2, flag.set).start()
    t = time.perf_counter()
    with pytest.raises(Cancelled):
        restore_onnx.restore_learned(model, distorted, stretch, cancel=flag.is_set)
    assert time.perf_counter() - t < 1.5


@pytest.mark.skipif(not restore_onnx.SHIPPED_MODEL.is_file(), reason="no shipped model")
def test_shipped_model_loads_verified_and_keeps_well_sampled_pixels(pair):
    distorted, stretch = pair
    meta = restore_onnx.verify_checksum(restore_onnx.SHIPPED_MODEL)
    assert meta and meta["contract"] == restore_onnx.load_model().contract
    assert restore.resolve_backend("auto") in ("learned", "diffusion")
    out = restore.get_restorer("learned").restore(distorted, stretch, RestoreSettings())
    untouched = restore_onnx.composite_weight(stretch) == 0
    assert np.array_equal(out[untouched], distorted[untouched])
    holes = np.zeros(stretch.shape, bool)
    holes[100:110, 20:60] = True
    filled = restore.get_restorer("learned").restore(distorted, stretch, RestoreSettings(),
                                                     holes=holes)
    kept = untouched & ~holes
    assert np.array_equal(filled[kept], distorted[kept])


def test_the_shipped_backend_uses_the_hole_model_only_with_holes(monkeypatch):
    from editor import restore_onnx
    used = []
    real = restore_onnx.load_model
    monkeypatch.setattr(restore_onnx, "load_model", lambda p=None: used.append(p) or real(p))
    assert real(restore_onnx.SHIPPED_HOLES_MODEL).contract == "unroll-restorer-v2"
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (64, 128, 3), dtype=np.uint8)
    stretch = np.full((64, 128), 0.5, np.float32)
    holes = np.zeros((64, 128), bool)
    holes[20:30, 40:60] = True
    backend = restore.get_restorer("learned")
    backend.restore(image, stretch, RestoreSettings())
    backend.restore(image, np.where(holes, np.float32(1 / 16), stretch), RestoreSettings(),
                    holes=holes)
    assert used == [None, restore_onnx.SHIPPED_HOLES_MODEL]
