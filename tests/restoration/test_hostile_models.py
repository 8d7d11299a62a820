"""Hostile model files (issue 16, items 3 and 8): external data reaching outside the model's
folder, for every model Unroll loads; and depth models, restorers and diffusion folders whose
inputs, outputs or runs used to end as an internal error (exit 70) instead of one line."""

import os
import re
import shutil
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
import onnxruntime as ort  # noqa: E402
from onnx import TensorProto as T  # noqa: E402
from onnx import helper as h  # noqa: E402
from onnx import numpy_helper as nh  # noqa: E402
from packaging.version import Version  # noqa: E402

from editor.cli import commands as cli  # noqa: E402
from editor.restoration import diffusion  # noqa: E402
from editor import restore_onnx, warp  # noqa: E402
from editor.geometry import synth  # noqa: E402
from editor.restoration.depth_model import (DepthModelError, estimate_depth,  # noqa: E402
                                            load_depth_model)
from editor.restoration.onnx_session import make_session  # noqa: E402
from editor.restoration.restore import RestoreError, RestoreSettings  # noqa: E402

from test_depth_model import SIZE, oracle_model  # noqa: E402
from test_restore_onnx import ours  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OPSET = [h.make_opsetid("", 17)]


def save(graph, path):
    onnx.save(h.make_model(graph, opset_imports=OPSET), str(path))
    return path


def external(name, location, values=(1.0, 2.0, 3.0, 4.0)):
    """A float tensor whose data is in `location` (the file is not written here)."""
    t = T(name=name, data_type=T.FLOAT, dims=[len(values)], data_location=T.EXTERNAL)
    for key, value in (("location", location), ("offset", "0"),
                       ("length", str(4 * len(values)))):
        t.external_data.add(key=key, value=value)
    return t


def reaching(path, location, where="initializer"):
    """y = x + w, with w's data in `location`: as an initializer, a Constant node's value,
    or a Constant inside an If's branch (a subgraph)."""
    x = h.make_tensor_value_info("x", T.FLOAT, [4])
    y = h.make_tensor_value_info("y", T.FLOAT, [4])
    if where == "initializer":
        return save(h.make_graph([h.make_node("Add", ["x", "w"], ["y"])], "g", [x], [y],
                                 [external("w", location)]), path)
    constant = h.make_node("Constant", [], ["w"], value=external("w", location))
    if where == "constant":
        return save(h.make_graph([constant, h.make_node("Add", ["x", "w"], ["y"])], "g",
                                 [x], [y]), path)
    branch = h.make_graph([constant], "branch", [], [h.make_tensor_value_info("w", T.FLOAT, [4])])
    nodes = [h.make_node("Constant", [], ["c"], value=nh.from_array(np.array(True))),
             h.make_node("If", ["c"], ["v"], then_branch=branch, else_branch=branch),
             h.make_node("Add", ["x", "v"], ["y"])]
    return save(h.make_graph(nodes, "g", [x], [y]), path)


@pytest.fixture
def outside(tmp_path):
    """A model folder, and a secret file beside it that no model may read."""
    folder = tmp_path / "models"
    folder.mkdir()
    secret = tmp_path / "secret.bin"
    np.arange(4, dtype=np.float32).tofile(secret)
    os.symlink(secret, folder / "link.bin")
    (folder / "sub").mkdir()
    return folder, secret


@pytest.fixture
def onnxruntime_never_opens(monkeypatch):
    """Stand in for onnxruntime 1.16, which read whatever a location named: record every
    session made. The check must refuse the file before onnxruntime sees it."""
    opened = []

    def session(path, *args, **kwargs):
        opened.append(path)
        raise AssertionError("onnxruntime was given the file")
    monkeypatch.setattr(ort, "InferenceSession", session)
    return opened


def _diffusion_folder(folder: Path, text_encoder: Path) -> Path:
    """The least a diffusion folder needs to reach its first model: the parts' files and a
    tokenizer (their contents are never read before the text encoder is opened)."""
    for part in ("unet", "vae_decoder"):
        (folder / part).mkdir(parents=True)
        (folder / part / "model.onnx").write_bytes(b"")
    (folder / "tokenizer").mkdir()
    for name in ("vocab.json", "merges.txt"):
        (folder / "tokenizer" / name).write_text("")
    (folder / "text_encoder").mkdir()
    shutil.move(text_encoder, folder / "text_encoder" / "model.onnx")
    for extra in text_encoder.parent.glob("*.bin"):
        shutil.copy(extra, folder / "text_encoder" / extra.name, follow_symlinks=False)
    return folder / "text_encoder" / "model.onnx"


LOADERS = {
    "depth": load_depth_model,
    "restorer": restore_onnx.load_model,
    "diffusion": lambda path: diffusion.load_pipeline(path.parent.parent),
}


@pytest.fixture(scope="module")
def encoded():
    """The demo world with 0.3 / distance in every channel (what the oracle reads) and its
    true depth."""
    render = synth.render_demo(0.0, 0.0, 256)
    code = np.clip(np.rint(255 * np.clip(0.3 / render.depth, 0, 1)), 0, 255).astype(np.uint8)
    return render.depth, np.repeat(code[:, :, None], 3, axis=2)


def one_line(code, capfd, command):
    """The CLI's single error line, after checking it exited 1 (not 70, "a bug") and that
    onnxruntime's own log added no lines of its own."""
    err = capfd.readouterr().err.splitlines()
    lines = [x for x in err if x.startswith("unroll ")]
    assert code == 1 and len(lines) == 1 and lines[0].startswith(f"unroll {command}: error: ")
    assert not [x for x in err if ":onnxruntime:" in x]
    return lines[0]


@pytest.fixture
def pano(tmp_path, encoded):
    path = tmp_path / "p.png"
    cv2.imwrite(str(path), encoded[1])
    return path


# -- item 3: external data stays inside the model's folder -----------------------------------------
@pytest.mark.parametrize("loader", list(LOADERS))
@pytest.mark.parametrize("location, needle", [
    ("../secret.bin", "'..'"),
    ("sub/../../secret.bin", "'..'"),
    ("ABSOLUTE", "absolute path"),
    ("link.bin", "leads outside the model's folder"),
    ("missing.bin", "no such file"),
    (".", "is a folder"),
])
def test_external_data_outside_the_folder_is_refused_before_onnxruntime(
        tmp_path, outside, onnxruntime_never_opens, loader, location, needle):
    folder, secret = outside
    location = str(secret) if location == "ABSOLUTE" else location
    path = reaching(folder / "m.onnx", location)
    if loader == "diffusion":
        path = _diffusion_folder(tmp_path / "sd", path)
    with pytest.raises(RestoreError) as err:
        LOADERS[loader](path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and needle in message and "\n" not in message
    assert repr(location) in message and onnxruntime_never_opens == []


@pytest.mark.parametrize("where", ["constant", "subgraph"])
@pytest.mark.parametrize("loader", list(LOADERS))
def test_external_data_is_found_wherever_a_tensor_can_sit(tmp_path, outside,
                                                         onnxruntime_never_opens, loader, where):
    folder, _ = outside
    path = reaching(folder / "m.onnx", "../secret.bin", where)
    if loader == "diffusion":
        path = _diffusion_folder(tmp_path / "sd", path)
    with pytest.raises(RestoreError, match="'..'"):
        LOADERS[loader](path)
    assert onnxruntime_never_opens == []


def test_external_data_inside_the_folder_loads_and_runs(tmp_path, outside):
    folder, _ = outside
    (folder / "sub" / "w.bin").write_bytes(np.array([1, 2, 3, 4], np.float32).tobytes())
    session = make_session(reaching(folder / "m.onnx", "sub/w.bin", "subgraph"))
    assert session.run(None, {"x": np.zeros(4, np.float32)})[0].tolist() == [1, 2, 3, 4]
    # A real depth model saved with its weights beside it, as exporters write large ones.
    model = onnx.load(str(oracle_model(tmp_path / "oracle.onnx")))
    onnx.save(model, str(folder / "depth.onnx"), save_as_external_data=True,
              location="depth.onnx_data", size_threshold=0)
    assert load_depth_model(folder / "depth.onnx").size == (SIZE, SIZE)


def test_the_command_line_refuses_it_in_one_line(tmp_path, outside, pano, capfd):
    folder, secret = outside
    evil = reaching(folder / "evil.onnx", "link.bin")
    assert cli.run(["depth", str(pano), str(tmp_path / "d.npy"), "--model", str(evil)]) == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert err == [f"unroll depth: error: {evil}: tensor 'w' keeps its data in 'link.bin': "
                   f"leads outside the model's folder (to {secret.resolve()}); external "
                   "data must be a file inside the model's folder"]
    assert not (tmp_path / "d.npy").exists()


def test_the_onnxruntime_floor_refuses_such_locations_itself(outside):
    """pyproject's lower bound is the first onnxruntime that refuses them (1.24.1, with
    microsoft/onnxruntime#26776), and the installed one meets it and does refuse them."""
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    spec = next(d for d in deps if re.match(r"onnxruntime\b", d))
    floor = Version(re.search(r">=\s*([\w.]+)", spec).group(1))
    assert floor >= Version("1.24.1") and Version(ort.__version__) >= floor
    folder, secret = outside
    for location in ("../secret.bin", str(secret), "link.bin"):
        with pytest.raises(Exception, match="External data path"):
            ort.InferenceSession(str(reaching(folder / "m.onnx", location)),
                                 providers=["CPUExecutionProvider"])


def test_a_model_naming_a_location_that_does_not_parse_is_refused(tmp_path, outside,
                                                                  onnxruntime_never_opens):
    """Cut short, the reader cannot tell where its tensors' data is: refused, not guessed."""
    folder, _ = outside
    whole = reaching(folder / "whole.onnx", "link.bin").read_bytes()
    cut = folder / "cut.onnx"
    cut.write_bytes(whole[:whole.index(b"location") + 12])
    with pytest.raises(RestoreError, match=f"^{re.escape(str(cut))}: not an ONNX model"):
        load_depth_model(cut)
    assert onnxruntime_never_opens == []


# -- item 8: a diffusion folder with a corrupt model -----------------------------------------------
def _plain(path):
    graph = h.make_graph([h.make_node("Identity", ["x"], ["y"])], "plain",
                         [h.make_tensor_value_info("x", T.FLOAT, [4])],
                         [h.make_tensor_value_info("y", T.FLOAT, [4])])
    return save(graph, path)


@pytest.mark.parametrize("part", ["text_encoder", "unet"])
@pytest.mark.parametrize("corrupt", [b"not a model", "truncated"])
def test_a_diffusion_folder_with_a_corrupt_model_is_one_error_naming_it(tmp_path, pano, capfd,
                                                                        part, corrupt):
    encoder = _diffusion_folder(tmp_path / "sd", _plain(tmp_path / "te.onnx"))
    folder = encoder.parent.parent
    bad = folder / part / "model.onnx"
    bad.write_bytes(_plain(tmp_path / "whole.onnx").read_bytes()[:40] if corrupt == "truncated"
                    else corrupt)
    with pytest.raises(RestoreError) as err:
        diffusion.load_pipeline(folder)
    assert str(err.value).startswith(f"{bad}: onnxruntime cannot load it (")
    code = cli.run(["restore", str(pano), str(tmp_path / "o.png"), "--backend", "diffusion",
                    "--model", str(folder)])
    assert f"{bad}: onnxruntime cannot load it (" in one_line(code, capfd, "restore")


# -- item 8: depth models --------------------------------------------------------------------------
def retyped(path, elem):
    """The oracle depth model with its input and output in `elem`, as an fp16 export has
    them: a Cast at either end."""
    model = onnx.load(str(oracle_model(path)))
    graph = model.graph
    for node in graph.node:
        ins = ["x_in" if n == "pixel_values" else n for n in node.input]
        outs = ["d_out" if n == "predicted_depth" else n for n in node.output]
        del node.input[:], node.output[:]
        node.input.extend(ins)
        node.output.extend(outs)
    graph.node.insert(0, h.make_node("Cast", ["pixel_values"], ["x_in"], to=T.FLOAT))
    graph.node.append(h.make_node("Cast", ["d_out"], ["predicted_depth"], to=elem))
    graph.input[0].type.tensor_type.elem_type = elem
    graph.output[0].type.tensor_type.elem_type = elem
    onnx.save(model, str(path))
    return path


def disparity_like(path, in_type=T.FLOAT, in_shape=(1, 3, SIZE, SIZE), output="ok"):
    """pixel_values → predicted_depth = its red channel + 2, [1,H,W]; `output` "nan", "inf",
    "planes" (all three channels, [1,3,H,W]), "empty" ([1,0,W]) or "runtime" (a Reshape
    that fails when the model runs)."""
    f = T.FLOAT
    inits = [nh.from_array(np.array(v, np.int64), n) for n, v in
             (("c0", [0]), ("c1", [1]), ("ax", [1]), ("bad", [1, 100, 100]))]
    inits += [nh.from_array(np.array(v, np.float32), n) for n, v in (("two", 2.0), ("zero", 0.0))]
    nodes = [h.make_node("Cast", ["pixel_values"], ["x"], to=f),
             h.make_node("Slice", ["x", "c0", "c1", "ax"], ["red"]),
             h.make_node("Squeeze", ["red", "ax"], ["plane"]),
             h.make_node("Add", ["plane", "two"], ["d"])]
    nodes += {
        "ok": [h.make_node("Identity", ["d"], ["predicted_depth"])],
        "nan": [h.make_node("Mul", ["d", "zero"], ["z"]),
                h.make_node("Div", ["z", "zero"], ["predicted_depth"])],
        "inf": [h.make_node("Div", ["d", "zero"], ["predicted_depth"])],
        "planes": [h.make_node("Identity", ["x"], ["predicted_depth"])],
        "empty": [h.make_node("Slice", ["d", "c0", "c0", "ax"], ["predicted_depth"])],
        "runtime": [h.make_node("Reshape", ["d", "bad"], ["predicted_depth"])],
    }[output]
    graph = h.make_graph(nodes, "disparity",
                         [h.make_tensor_value_info("pixel_values", in_type, list(in_shape))],
                         [h.make_tensor_value_info("predicted_depth", f, [1, "h", "w"])], inits)
    return save(graph, path)


def moge_like(path, points="ok", scale=(2.0,)):
    """MoGe's names: image → points (the pixel's RGB + 1 as x, y, z), mask (all valid),
    metric_scale = `scale`; points "small" (a quarter of the input's size) or "nan"."""
    f = T.FLOAT
    inits = [nh.from_array(np.array(v, np.float32), n) for n, v in
             (("one", 1.0), ("zero", 0.0), ("scale", list(scale)))]
    inits += [nh.from_array(np.array(v, np.int64), n) for n, v in
              (("c0", [0, 0]), ("half", [SIZE // 2, SIZE // 2]), ("ax", [1, 2]))]
    nodes = [h.make_node("Transpose", ["image"], ["hwc"], perm=[0, 2, 3, 1]),
             h.make_node("Add", ["hwc", "one"], ["pts"]),
             h.make_node("ReduceMean", ["image"], ["m"], axes=[1], keepdims=0),
             h.make_node("Mul", ["m", "zero"], ["m0"]),
             h.make_node("Add", ["m0", "one"], ["mask"]),
             h.make_node("Identity", ["scale"], ["metric_scale"])]
    nodes += {"ok": [h.make_node("Identity", ["pts"], ["points"])],
              "small": [h.make_node("Slice", ["pts", "c0", "half", "ax"], ["points"])],
              "nan": [h.make_node("Mul", ["pts", "zero"], ["p0"]),
                      h.make_node("Div", ["p0", "zero"], ["points"])]}[points]
    graph = h.make_graph(nodes, "moge", [h.make_tensor_value_info("image", f, [1, 3, SIZE, SIZE])],
                         [h.make_tensor_value_info("points", f, [1, "h", "w", 3]),
                          h.make_tensor_value_info("mask", f, [1, "h", "w"]),
                          h.make_tensor_value_info("metric_scale", f, ["n"])], inits)
    # opset 13: ReduceMean's axes an attribute
    onnx.save(h.make_model(graph, opset_imports=[h.make_opsetid("", 13)]), str(path))
    return path


@pytest.mark.parametrize("elem, dtype", [(T.FLOAT16, np.float16), (T.DOUBLE, np.float64)])
def test_a_float16_or_float64_depth_model_is_fed_its_own_type(tmp_path, encoded, elem, dtype):
    truth, image = encoded
    model = load_depth_model(retyped(tmp_path / "m.onnx", elem))
    depth = estimate_depth(model, image, 0.3)
    near = np.isfinite(truth) & (truth < 3.0)
    assert np.median(np.abs(depth[near] / truth[near] - 1)) < 0.03 and model.dtype is dtype


@pytest.mark.parametrize("build, needle", [
    (dict(in_type=T.INT64), "its input pixel_values is tensor(int64); an image input is float"),
    (dict(in_shape=(1, 3, 0, 0)), "pixels a side"),
    (dict(in_shape=(1, 3, 100000, 200000)), "pixels a side"),
    (dict(in_shape=(4, 3, SIZE, SIZE)), "a batch of 4"),
])
def test_a_depth_model_that_cannot_be_fed_is_refused_at_load(tmp_path, build, needle):
    path = disparity_like(tmp_path / "m.onnx", **build)
    with pytest.raises(DepthModelError) as err:
        load_depth_model(path)
    assert str(err.value).startswith(f"{path}: ") and needle in str(err.value)


@pytest.mark.parametrize("build, needle", [
    (lambda p: disparity_like(p, output="nan"), "predicted_depth has NaN or infinite values"),
    (lambda p: disparity_like(p, output="inf"), "predicted_depth has NaN or infinite values"),
    (lambda p: disparity_like(p, output="planes"), "predicted_depth is [1, 3, 64, 64] of float32"),
    (lambda p: disparity_like(p, output="empty"), "predicted_depth is [1, 0, 64]"),
    (lambda p: disparity_like(p, in_shape=(1, 3, "h", "w"), output="runtime"),
     "inference failed"),
    (lambda p: moge_like(p, points="small"), "points is [1, 32, 32, 3] of float32; expected"),
    (lambda p: moge_like(p, points="nan"), "points has NaN or infinite values"),
    (lambda p: moge_like(p, scale=()), "metric_scale is [0] of float32; expected [1]"),
    (lambda p: moge_like(p, scale=(float("nan"),)), "metric_scale has NaN"),
    (lambda p: moge_like(p, scale=(-1.0,)), "expected a positive scale"),
])
def test_a_depth_model_whose_run_goes_wrong_is_one_error_naming_it(tmp_path, encoded, build,
                                                                   needle):
    model = load_depth_model(build(tmp_path / "m.onnx"))
    with pytest.raises(DepthModelError) as err:
        estimate_depth(model, encoded[1], 0.3, view_size=64)
    message = str(err.value)
    assert message.startswith(f"{model.path}: ") and needle in message and "\n" not in message


def test_a_moge_model_that_fits_its_contract_runs(tmp_path, encoded):
    """The builder above, unbroken: what the broken variants are measured against."""
    depth = estimate_depth(load_depth_model(moge_like(tmp_path / "m.onnx")), encoded[1], 0.3,
                           view_size=64)
    assert depth.shape == encoded[0].shape


class _OutOfMemory:
    """A session whose every run runs out of memory."""

    def run(self, *args, **kwargs):
        raise MemoryError()


def test_out_of_memory_while_estimating_is_one_error_naming_the_model(tmp_path, encoded):
    model = load_depth_model(oracle_model(tmp_path / "m.onnx"))
    model.session = _OutOfMemory()
    with pytest.raises(DepthModelError, match=f"^{re.escape(str(model.path))}: out of memory"):
        estimate_depth(model, encoded[1], 0.3, view_size=64)


def test_unroll_depth_with_a_model_returning_nan_exits_1(tmp_path, pano, capfd):
    model = disparity_like(tmp_path / "nan.onnx", output="nan")
    code = cli.run(["depth", str(pano), str(tmp_path / "d.npy"), "--model", str(model)])
    assert "nan.onnx: its output predicted_depth has NaN" in one_line(code, capfd, "depth")
    assert not (tmp_path / "d.npy").exists()


# -- item 8: restorers -----------------------------------------------------------------------------
def shrinking(path, size):
    """Our v2 contract's names and ranks, but the output is the input's first size×size
    pixels (1×1, 8×8: not the size it was given)."""
    starts, ends, axes = ([0, 0, 0], [3, size, size], [1, 2, 3])
    inits = [nh.from_array(np.array(v, np.int64), n)
             for n, v in (("s", starts), ("e", ends), ("a", axes))]
    graph = h.make_graph([h.make_node("Slice", ["image", "s", "e", "a"], ["restored"])], "small",
                         [h.make_tensor_value_info("image", T.FLOAT, [1, 5, "h", "w"])],
                         [h.make_tensor_value_info("restored", T.FLOAT, [1, 3, "h", "w"])],
                         inits)
    return save(graph, path)


def poisoned_lama(path):
    """LaMa's contract, returning an 8×8 image."""
    inits = [nh.from_array(np.array(v, np.int64), n)
             for n, v in (("s", [0, 0]), ("e", [8, 8]), ("a", [2, 3]))]
    graph = h.make_graph([h.make_node("Slice", ["image", "s", "e", "a"], ["output"])], "lama",
                         [h.make_tensor_value_info("image", T.FLOAT, [1, 3, 512, 512]),
                          h.make_tensor_value_info("mask", T.FLOAT, [1, 1, 512, 512])],
                         [h.make_tensor_value_info("output", T.FLOAT, [1, 3, 512, 512])], inits)
    return save(graph, path)


def nan_restorer(path):
    """Our v1 contract, its output NaN."""
    model = onnx.load(str(ours(path)))
    model.graph.initializer.append(nh.from_array(np.array(0.0, np.float32), "nought"))
    out = model.graph.node[-1]
    out.output[0] = "lifted"
    model.graph.node.extend([h.make_node("Mul", ["lifted", "nought"], ["z"]),
                             h.make_node("Div", ["z", "nought"], ["restored"])])
    onnx.save(model, str(path))
    return path


@pytest.fixture(scope="module")
def pair():
    img = synth.render_demo(0, 0, 256).image
    return warp.warp_panorama(img, 0.0, 0.5), warp.stretch_map(img.shape, 0.0, 0.5)


@pytest.mark.parametrize("build, needle", [
    (lambda p: shrinking(p, 1), "its output restored is [1, 3, 1, 1]; expected [1, 3, "),
    (lambda p: shrinking(p, 8), "its output restored is [1, 3, 8, 8]; expected [1, 3, "),
    (poisoned_lama, "its output output is [1, 3, 8, 8]; expected [1, 3, 512, 512]"),
    (nan_restorer, "its output restored has NaN or infinite values"),
])
def test_a_restorer_returning_another_size_or_nan_is_one_error(tmp_path, pair, build, needle):
    path = build(tmp_path / "m.onnx")
    with pytest.raises(RestoreError) as err:
        restore_onnx.LearnedRestorer().restore(*pair, RestoreSettings(model=str(path)))
    assert str(err.value).startswith(f"{path}: ") and needle in str(err.value)


def test_unroll_restore_with_a_1x1_restorer_exits_1(tmp_path, pano, capfd):
    model = shrinking(tmp_path / "tiny.onnx", 1)
    code = cli.run(["restore", str(pano), str(tmp_path / "o.png"), "--backend", "learned",
                    "--model", str(model)])
    assert "tiny.onnx: its output restored is [1, 3, 1, 1]" in one_line(code, capfd, "restore")
