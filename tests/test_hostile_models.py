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

from editor import cli, diffusion, restore_onnx, synth  # noqa: E402
from editor.depth_model import load_depth_model  # noqa: E402
from editor.onnx_session import make_session  # noqa: E402
from editor.restore import RestoreError  # noqa: E402

from test_depth_model import SIZE, oracle_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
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
