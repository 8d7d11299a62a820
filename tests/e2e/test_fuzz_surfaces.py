"""A structure-aware fuzzer of the newer ways in (issue 16): valid inputs mutated where the
parsers look — a depth file's header, a model's signature, a world file's rows, an HTTP
request's line and headers — run through the real code. Only documented errors come out:
no traceback, no exit status 70, no hang, and an input file a failed command read is
unchanged. Hypothesis draws the same cases on every machine (the conftest's profile);
the budget is bounded per surface."""

import contextlib
import hashlib
import io
import socket
import sqlite3
import struct
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from editor.cli import commands as cli
from editor.world import depth, document, images
from editor.ops import spawn, worlds
from editor import tours

FUZZ = settings(max_examples=30, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
ODD_NUMBERS = [0, -1, 1, 2, 3, 7, 64, 65535, 2**31 - 1, 2**31, 2**63 - 1, -2**63,
               100000, 200000, 1 << 40]
ODD_VALUES = [None, 0, -1, 1, 2**63 - 1, 1e308, -1e308, 1e-300, 0.5, "", "x", "s1", "../x",
              "\x00", "é" * 10, b"", b"\x89PNG\r\n\x1a\n", "[]", "{}", '{"parent": 1}']


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_cli(argv) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.run([str(a) for a in argv])
    return code, err.getvalue()


def assert_documented(code: int, err: str) -> None:
    assert code in (0, 1), err
    assert "Traceback" not in err and "internal error" not in err, err
    if code == 1:
        assert len(err.strip().splitlines()) == 1, err


# -- depth files ---------------------------------------------------------------------------------
def npy_bytes(shape, descr, fortran, payload: bytes) -> bytes:
    header = repr({"descr": descr, "fortran_order": fortran, "shape": tuple(shape)})
    header = header.encode("latin1")
    pad = 64 - (10 + len(header) + 1) % 64
    header += b" " * pad + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + payload


@FUZZ
@given(shape=st.lists(st.sampled_from(ODD_NUMBERS + [32, 64]), min_size=0, max_size=4),
       descr=st.sampled_from(["<f4", "<f2", "<f8", ">f4", "|b1", "<i8", "|u1", "|O", "<U4",
                              "<c8", "V8", "bogus"]),
       fortran=st.booleans(), payload=st.integers(0, 64 * 32 * 8 + 16),
       fill=st.sampled_from([0.0, 1.0, -1.0, np.nan, np.inf]))
def test_npy_depth_headers(tmp_path, shape, descr, fortran, payload, fill):
    data = np.full(payload // 4 + 1, fill, np.float32).tobytes()[:payload]
    path = tmp_path / "d.npy"
    path.write_bytes(npy_bytes(shape, descr, fortran, data))
    try:
        d = depth.load_depth(path, (32, 64, 3))
    except depth.DepthFileError:
        return
    assert d.shape == (32, 64) and d.dtype == np.float32 and (d > 0).all()


@FUZZ
@given(cut=st.integers(0, 600), flips=st.lists(st.tuples(st.integers(0, 600),
                                                          st.integers(0, 255)), max_size=6))
def test_exr_depth_bytes(tmp_path, cut, flips):
    good = tmp_path / "good.exr"
    depth.save_depth(good, np.linspace(1, 9, 32 * 64, dtype=np.float32).reshape(32, 64))
    data = bytearray(good.read_bytes())
    for at, value in flips:
        if at < len(data):
            data[at] = value
    path = tmp_path / "d.exr"
    path.write_bytes(bytes(data[:cut] if cut < len(data) else data))
    try:
        d = depth.load_depth(path, (32, 64, 3))
    except depth.DepthFileError:
        return
    assert d.shape == (32, 64) and np.isfinite(d[np.isfinite(d)]).all()


# -- depth models: the signature a parser reads ---------------------------------------------------
onnx = pytest.importorskip("onnx")


def depth_model(path, in_type, in_dims, out_dims, out_type, value):
    from onnx import TensorProto, helper
    types = {"float": TensorProto.FLOAT, "float16": TensorProto.FLOAT16,
             "double": TensorProto.DOUBLE, "int64": TensorProto.INT64, "bool": TensorProto.BOOL}
    nodes = [helper.make_node("ConstantOfShape", ["shape"], ["predicted_depth"],
                              value=helper.make_tensor("v", types[out_type], [1], [value]))]
    graph = helper.make_graph(
        nodes, "fuzz", [helper.make_tensor_value_info("pixel_values", types[in_type], in_dims)],
        [helper.make_tensor_value_info("predicted_depth", types[out_type], None)],
        [helper.make_tensor("shape", TensorProto.INT64, [len(out_dims)], out_dims)])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), path)


DIM = st.sampled_from([1, 3, 0, 16, 32, 7, 5000, "h", None])


@FUZZ
@given(in_type=st.sampled_from(["float", "float16", "double", "int64", "bool"]),
       in_dims=st.lists(DIM, min_size=0, max_size=5),
       out_dims=st.lists(st.sampled_from([1, 0, 16, 32, 3, 2]), min_size=0, max_size=4),
       out_type=st.sampled_from(["float", "float16", "double", "int64", "bool"]),
       value=st.sampled_from([1.0, 0.0, -1.0, float("nan"), float("inf")]))
def test_depth_model_signatures(tmp_path, small_demo_pano, in_type, in_dims, out_dims,
                                out_type, value):
    from editor.restoration.depth_model import DepthModelError, estimate_depth, load_depth_model
    from editor.restoration.restore import RestoreError
    path = tmp_path / "m.onnx"
    if out_type == "bool" or out_type == "int64":
        value = int(value == value and abs(value) != float("inf") and value)
    try:
        depth_model(path, in_type, in_dims, out_dims, out_type, value)
    except (ValueError, TypeError):
        return  # onnx itself would not write such a model
    pano = small_demo_pano[::4, ::4].copy()
    try:
        model = load_depth_model(path)
        d = estimate_depth(model, pano)
    except (DepthModelError, RestoreError):
        return
    assert d.shape == pano.shape[:2] and not np.isnan(d).any() and (d > 0).all()


# -- world files through add, reheal and grow ------------------------------------------------------
@pytest.fixture(scope="module")
def base_world(tmp_path_factory, small_demo_pano):
    folder = tmp_path_factory.mktemp("fuzz-world")
    pano = small_demo_pano[::4, ::4].copy()
    world = worlds.world_from_panorama(pano, "Fuzz", "a plaza", "test")
    spawn.apply_spawn(world, spawn.spawn_scene(pano, spawn.SpawnRequest("s1", 0.0, 0.3)))
    path = folder / "base.world"
    document.save_world(world, path).close()
    images.save_image(folder / "p.png", pano)
    depth.save_depth(folder / "d.npy", np.full(pano.shape[:2], 2.0, np.float32))
    return folder


WORLD_EDITS = st.tuples(
    st.sampled_from(["scenes", "links", "meta", "images"]),
    st.sampled_from(["id", "title", "x", "y", "col", "row", "width", "height", "lineage",
                     "depth_origin", "source", "target", "yaw", "distance", "key", "value",
                     "scene", "kind", "format", "data", "ord", "prompt"]),
    st.sampled_from(ODD_VALUES), st.sampled_from(["update", "delete", "duplicate"]))
COMMANDS = st.sampled_from([
    ["add", "{w}", "{p}", "--at", "0.6", "0"], ["add", "{w}", "{p}", "--at", "0", "0.3",
                                                "--depth", "{d}"],
    ["reheal", "{w}", "s2"], ["reheal", "{w}", "s1", "--out", "{o}"],
    ["grow", "{w}", "--rings", "1", "--step", "0.3"],
    ["export", "{w}", "{o}.glb", "--format", "glb", "--force"],
    ["export", "{w}", "{o}.ply", "--format", "ply", "--force"],
    ["info", "{w}", "--json"]])


def mutate_world(path: Path, edits) -> None:
    conn = sqlite3.connect(path)
    columns = {t: [r[1] for r in conn.execute(f"PRAGMA table_info({t})")]
               for t in ("scenes", "links", "meta", "images")}
    for table, column, value, how in edits:
        try:
            if how == "delete":
                conn.execute(f"DELETE FROM {table} WHERE rowid = (SELECT min(rowid) FROM "
                             f"{table})")
            elif column in columns[table] and how == "update":
                conn.execute(f"UPDATE {table} SET {column} = ? WHERE rowid = (SELECT "
                             f"max(rowid) FROM {table})", (value,))
            elif how == "duplicate":
                conn.execute(f"INSERT OR IGNORE INTO {table} SELECT * FROM {table} LIMIT 1")
        except sqlite3.Error:
            pass
    conn.commit()
    conn.close()


@settings(FUZZ, max_examples=40)
@given(edits=st.lists(WORLD_EDITS, min_size=0, max_size=3), command=COMMANDS)
def test_commands_on_mutated_worlds(base_world, tmp_path, edits, command):
    w = tmp_path / "w.world"
    w.write_bytes((base_world / "base.world").read_bytes())
    mutate_world(w, edits)
    inputs = {p: digest(p) for p in (base_world / "p.png", base_world / "d.npy")}
    before = digest(w)
    argv = [a.format(w=w, p=base_world / "p.png", d=base_world / "d.npy", o=tmp_path / "o")
            for a in command]
    code, err = run_cli(argv)
    assert_documented(code, err)
    assert {p: digest(p) for p in inputs} == inputs
    if code == 1:
        assert digest(w) == before, f"a failed {command[0]} changed the world: {err}"


@settings(FUZZ, max_examples=15)
@given(titles=st.lists(st.text(max_size=30), min_size=1, max_size=3),
       places=st.lists(st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)), min_size=1,
                       max_size=3),
       with_depth=st.lists(st.booleans(), min_size=3, max_size=3),
       fmt=st.sampled_from(["glb", "ply"]))
def test_3d_exports_of_odd_worlds(tmp_path, small_demo_pano, titles, places, with_depth, fmt):
    from editor.world.model import Scene, World, WorldError
    pano = small_demo_pano[::4, ::4].copy()
    world = World("W", "")
    for n, (title, place) in enumerate(zip(titles, places)):
        d = spawn.ImageRef(np.full(pano.shape[:2], 1.5 + n, np.float32)) \
            if with_depth[n] else None
        try:
            world.add_scene(Scene(f"s{n + 1}", title, place, None,
                                  panorama=spawn.ImageRef(pano), depth=d))
        except WorldError:
            return
    out = Path(tempfile.mkdtemp(dir=tmp_path)) / f"o.{fmt}"  # tmp_path outlives an example
    try:
        tours.export_world(world, out, fmt)
    except tours.ExportError:
        assert not out.exists()
        return
    data = out.read_bytes()
    if fmt == "glb":
        magic, version, length = struct.unpack("<4sII", data[:12])
        assert magic == b"glTF" and version == 2 and length == len(data)
    else:
        assert data.startswith(b"ply\nformat binary_little_endian 1.0\n")


# -- serve: requests shaped like HTTP, wrong where a parser looks -------------------------------------
@pytest.fixture(scope="module")
def served(tmp_path_factory, small_demo_pano):
    from editor.cli.serve import make_server
    folder = tmp_path_factory.mktemp("fuzz-serve")
    world = worlds.world_from_panorama(small_demo_pano[::4, ::4].copy(), "S", "", "test")
    tours.export_world(world, folder / "tour", "web")
    server = make_server(folder / "tour", 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()


METHODS = st.sampled_from(["GET", "HEAD", "POST", "PUT", "OPTIONS", "G\x00T", "get", "X" * 80])
TARGETS = st.sampled_from(["/", "/index.html", "/../../etc/passwd", "/%2e%2e/%2e%2e/etc/passwd",
                           "/scenes/../index.html", "//etc/passwd", "/index.html%00.png",
                           "/" + "a" * 9000, "/%", "/%zz", "/?x=%00", "/é", "*",
                           "http://127.0.0.1/", "/unroll-viewer.js", "/data/\x1b[31m"])
HEADERS = st.lists(st.sampled_from([
    "Host: 127.0.0.1", "Host: evil.example", "Host:", "Origin: http://evil.example",
    "Origin: null", "Sec-Fetch-Site: cross-site", "Sec-Fetch-Site: same-origin",
    "Sec-Fetch-Site: \x07", "Referer: http://evil.example/x", "Range: bytes=0-10",
    "Range: bytes=99999999-", "Range: bytes=-", "Content-Length: 5", "Content-Length: -1",
    "Content-Length: 99999999999", "Transfer-Encoding: chunked", "X: " + "y" * 70000,
    "Bad header line", "\x00: \x00"]), max_size=5)
VERSIONS = st.sampled_from(["HTTP/1.1", "HTTP/1.0", "HTTP/2.0", "HTTP/0.9", "FOO", ""])


def exchange(port: int, raw: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=15) as s:
        s.sendall(raw)
        s.shutdown(socket.SHUT_WR)
        chunks = []
        while True:
            chunk = s.recv(65536)
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)


@settings(FUZZ, max_examples=60)
@given(method=METHODS, target=TARGETS, version=VERSIONS, headers=HEADERS,
       tail=st.binary(max_size=40))
def test_serve_answers_every_request_shape(served, method, target, version, headers, tail):
    server, log = served, io.StringIO()
    port = server.server_address[1]
    headers = [h.replace("Host: 127.0.0.1", f"Host: 127.0.0.1:{port}") for h in headers]
    raw = (f"{method} {target} {version}\r\n" + "".join(h + "\r\n" for h in headers)
           + "\r\n").encode("utf-8", "surrogateescape") + tail
    with contextlib.redirect_stderr(log):  # the server's request log, from its threads
        answer = exchange(port, raw)
    foreign = any(h in headers for h in ("Sec-Fetch-Site: cross-site", "Origin: null",
                                         "Origin: http://evil.example",
                                         "Referer: http://evil.example/x"))
    if answer and not (version == "" and method == "GET"):  # HTTP/0.9: a bare page
        status = answer.split(b"\r\n", 1)[0]
        assert status.startswith(b"HTTP/1."), status
        code = int(status.split()[1])
        assert code in (200, 206, 301, 304, 400, 403, 404, 405, 408, 413, 414, 416, 431, 500,
                        501, 505), status
        if foreign and version.startswith("HTTP/1"):
            assert code not in (200, 206), "scene data for another site's page"
    assert "Traceback" not in log.getvalue()
    assert "\x1b" not in log.getvalue() and "\x00" not in log.getvalue()
    # The server still answers a plain request.
    plain = exchange(port, f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
    assert plain.startswith(b"HTTP/1.") and b" 200 " in plain.split(b"\r\n", 1)[0]
