"""Hostile files, second round: a name is the file it names, a world file runs no code,
outputs are regular files, and every bad input is one line (issue 16)."""

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from editor.world import document

ROOT = Path(__file__).resolve().parents[2]


def unroll(*args, cwd=None, timeout=300, **kwargs):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "editor", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=timeout, **kwargs)


def one_line_error(r, *needles):
    assert r.returncode == 1, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


# -- 1: a world is the file its path names ---------------------------------------------------
@pytest.mark.parametrize("name", ["a#b.world", "a?b.world", "pct%41.world", "sp ace.world",
                                  "q?mode=ro#.world"])
def test_a_world_path_with_uri_characters_is_that_file(tmp_path, small_world, name):
    decoy = tmp_path / name.split("#")[0].split("?")[0]  # what the unquoted URI would open
    decoy2 = tmp_path / "pctA.world"
    target = tmp_path / name
    document.save_world(small_world, target)
    world, doc = document.open_world(target)
    assert len(world.scenes) == 3
    # A save goes into the same file and nothing else appears beside it.
    world.title = "Renamed"
    doc.save(world)
    doc.close()
    assert document.open_world(target)[0].title == "Renamed"
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    assert not decoy2.exists() and (decoy == target or not decoy.exists())


def test_info_of_a_missing_hash_world_creates_nothing(tmp_path):
    r = unroll("info", tmp_path / "my#w.world")
    assert r.returncode == 1 and "no such file" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_add_to_a_hash_world_writes_only_that_world(tmp_path, small_world, small_demo_pano):
    from editor.world import images
    a, hashed = tmp_path / "a", tmp_path / "a#b.world"
    document.save_world(small_world, a)
    document.save_world(small_world, hashed)
    before = a.read_bytes()
    pano = tmp_path / "p.png"
    images.save_image(pano, small_demo_pano)
    r = unroll("add", hashed, pano, "--at", 5, 5)
    assert r.returncode == 0, r.stderr
    assert a.read_bytes() == before
    assert len(document.open_world(hashed)[0].scenes) == 4


# -- 2: a world file runs no code -------------------------------------------------------------
def _plant(path, sql):
    conn = sqlite3.connect(path)
    conn.executescript(sql)
    conn.close()


@pytest.mark.parametrize("sql, what", [
    ("CREATE TRIGGER wipe AFTER INSERT ON scenes BEGIN DELETE FROM scenes WHERE id != new.id;"
     " END;", "trigger 'wipe'"),
    ("CREATE VIEW v AS SELECT * FROM scenes;", "view 'v'"),
])
def test_a_world_with_sql_of_its_own_is_refused_and_left_alone(tmp_path, small_world, sql, what):
    w = tmp_path / "w.world"
    document.save_world(small_world, w)
    _plant(w, sql)
    before = w.read_bytes()
    with pytest.raises(document.WorldFileError, match="did not write"):
        document.open_world(w)
    r = unroll("spawn", w, "--from", "s1", "--yaw", 180, "--step", 0.3, "--proxy", "floor")
    one_line_error(r, str(w), what)
    assert w.read_bytes() == before


def test_schema_functions_are_not_trusted(tmp_path, small_world):
    """A DEFAULT in the file's own schema may not call functions with side effects."""
    w = tmp_path / "w.world"
    document.save_world(small_world, w)
    conn = document._connect(w, "rw")
    assert conn.execute("PRAGMA trusted_schema").fetchone()[0] == 0
    conn.close()


# -- 5: an image's header cannot make Unroll allocate what its data does not hold ------------
def _png(width, height, rows, colour=2, interlace=0):
    import struct
    import zlib

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    raw = b"".join(b"\0" + b"\x10" * (3 * width) for _ in range(rows))
    return (b"\x89PNG\r\n\x1a\n"
            + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, colour, 0, 0, interlace))
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def test_a_png_holding_two_of_its_rows_is_refused_before_decoding(tmp_path):
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_png(16384, 8192, 2))
    assert bomb.stat().st_size < 300
    # The child's peak from /proc (getrusage's ru_maxrss survives exec: it would be the
    # test process's own peak at fork).
    code = ("import sys\nfrom editor.world import images\n"
            "try:\n    images.load_panorama(sys.argv[1])\n"
            "except images.ImageLoadError as e:\n    print(e)\n"
            "print(next(l.split()[1] for l in open('/proc/self/status') "
            "if l.startswith('VmHWM')))")
    r = subprocess.run([sys.executable, "-c", code, str(bomb)], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=60)
    message, peak_kb = r.stdout.strip().splitlines()
    assert "truncated" in message and str(bomb) in message
    assert int(peak_kb) < 400_000  # the declared image alone would be 400 MB
    r = unroll("new", tmp_path / "w.world", "--image", bomb)
    one_line_error(r, str(bomb), "truncated")
    assert not (tmp_path / "w.world").exists()


def test_a_world_blob_that_holds_less_than_its_header_is_damaged(tmp_path, small_world):
    w = tmp_path / "w.world"
    document.save_world(small_world, w)
    conn = sqlite3.connect(w)
    conn.execute("UPDATE images SET data = ? WHERE scene = 's1' AND kind = 'panorama'",
                 (_png(512, 256, 2),))
    conn.execute("UPDATE scenes SET width = 512, height = 256 WHERE id = 's1'")
    conn.commit()
    conn.close()
    world, doc = document.open_world(w)
    with pytest.raises(document.WorldFileError, match="truncated"):
        world.scene("s1").panorama.get()
    doc.close()


@pytest.mark.parametrize("fmt, options", [("PNG", {}), ("PNG", {"interlace": 1}),
                                          ("JPEG", {}), ("JPEG", {"progressive": True}),
                                          ("WEBP", {}), ("TIFF", {"compression": "tiff_lzw"})])
@pytest.mark.parametrize("mode", ["RGB", "L", "P", "RGBA", "I;16"])
def test_whole_images_pass_and_cut_ones_do_not(tmp_path, fmt, options, mode):
    import numpy as np
    from PIL import Image
    from editor.world import image_data, images
    if (fmt, mode) in {("JPEG", "P"), ("JPEG", "I;16"), ("JPEG", "RGBA"), ("WEBP", "P"),
                       ("WEBP", "I;16")}:
        pytest.skip(f"{fmt} has no {mode}")
    rng = np.random.default_rng(1)
    rgb = Image.fromarray(rng.integers(0, 256, (96, 192, 3), dtype=np.uint8))
    image = rgb.convert("L").convert(mode) if mode == "I;16" else rgb.convert(mode)
    path = tmp_path / f"p.{fmt.lower()}"
    image.save(path, fmt, **options)
    assert image_data.missing_data(path, fmt, 192, 96) is None
    assert images.load_panorama(path).shape == (96, 192, 3)
    if fmt == "PNG":  # cut inside the pixel data, then re-close the file with an IEND
        data = path.read_bytes()
        idat = data.index(b"IDAT")
        cut = data[:idat + 200]
        assert image_data.missing_data(cut, "PNG", 192, 96) is not None


# -- 6: outputs are regular files --------------------------------------------------------------
def _specials(tmp_path):
    """A FIFO, a symbolic link to a file outside the folder, and (as root) a device node."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    outside = tmp_path.parent / f"{tmp_path.name}-outside"
    outside.write_bytes(b"keep me")
    link = tmp_path / "link"
    link.symlink_to(outside)
    made = {"fifo": fifo, "link": link}
    if os.geteuid() == 0:
        dev = tmp_path / "full"
        os.mknod(dev, 0o666 | 0o020000, os.makedev(1, 7))  # a char device like /dev/full
        made["device"] = dev
    return made, outside


def _same_kind(path, kind):
    import stat
    mode = os.lstat(path).st_mode
    return {"fifo": stat.S_ISFIFO, "link": stat.S_ISLNK, "device": stat.S_ISCHR}[kind](mode)


@pytest.mark.parametrize("suffix, make_args", [
    (".npy", lambda w, out: ("scene", w, "s1", "--depth", out)),
    (".exr", lambda w, out: ("scene", w, "s1", "--depth", out)),
    (".png", lambda w, out: ("scene", w, "s1", "--panorama", out)),
    (".jpg", lambda w, out: ("scene", w, "s1", "--panorama", out)),
    (".glb", lambda w, out: ("export", w, out, "--format", "glb", "--force")),
    (".ply", lambda w, out: ("export", w, out, "--format", "ply", "--force")),
    (".zip", lambda w, out: ("export", w, out, "--format", "web", "--zip", "--force")),
    (".world", lambda w, out: ("new", out, "--demo", "--width", 64)),
])
def test_outputs_that_are_not_regular_files_are_refused_and_kept(tmp_path, demo_depth_world,
                                                                 suffix, make_args):
    folder = tmp_path / "out"
    folder.mkdir()
    made, outside = _specials(folder)
    for kind, special in made.items():
        out = special.with_name(special.name + suffix)
        special.rename(out)
        r = unroll(*make_args(demo_depth_world, out), timeout=60)
        line = one_line_error(r, str(out))
        assert _same_kind(out, kind), (kind, line)
        out.rename(special)
    assert outside.read_bytes() == b"keep me"
    assert sorted(p.name for p in folder.iterdir()) == sorted(p.name for p in made.values())


@pytest.fixture
def demo_depth_world(tmp_path):
    w = tmp_path / "demo.world"
    r = unroll("new", w, "--demo", "--width", 128)
    assert r.returncode == 0, r.stderr
    return w


def test_an_output_that_becomes_a_link_while_written_is_not_followed(tmp_path):
    from editor.world import outputs
    target = tmp_path / "x.png"
    outside = tmp_path.parent / f"{tmp_path.name}-victim"
    outside.write_bytes(b"keep me")
    with pytest.raises(outputs.OutputError, match="symbolic link"):
        with outputs.replacing(target) as tmp:
            tmp.write_bytes(b"new")
            target.symlink_to(outside)
    assert outside.read_bytes() == b"keep me" and target.is_symlink()
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"]


# -- 8 (arguments) and 10 (one limit on every way in) ------------------------------------------
@pytest.mark.parametrize("args, needle", [
    (["new", "{w}", "--demo", "--width", "64", "--camera-height", "1e-300"], "--camera-height"),
    (["spawn", "{w0}", "--from", "s1", "--yaw", "0", "--step", "0.3", "--proxy", "floor",
      "--camera-height", "1e-300"], "--camera-height"),
    (["depth", "{pano}", "{out}", "--model", "m.onnx", "--camera-height", "1e-300"],
     "--camera-height"),
    (["new", "{w}", "--demo", "--width", "64", "--title", b"\xff\xfe".decode(
        "utf-8", "surrogateescape")], "--title is not valid UTF-8"),
])
def test_bad_arguments_are_one_line(tmp_path, args, needle):
    import numpy as np
    from editor.world import images
    w0 = tmp_path / "w0.world"
    assert unroll("new", w0, "--demo", "--width", 64).returncode == 0
    images.save_image(tmp_path / "p.png", np.zeros((32, 64, 3), np.uint8))
    names = {"w": tmp_path / "w.world", "w0": w0, "pano": tmp_path / "p.png",
             "out": tmp_path / "d.npy"}
    argv = [a.format(**names) for a in args]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "editor", *argv], capture_output=True, env=env,
                       timeout=120)  # bytes: the argument is not UTF-8
    assert r.returncode == 1, r.stderr
    lines = r.stderr.decode("utf-8", "replace").strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines
    assert not (tmp_path / "w.world").exists() and not (tmp_path / "d.npy").exists()


def test_a_non_utf8_path_is_still_a_file_name(tmp_path):
    w = os.fsencode(tmp_path) + b"/caf\xe9.world"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable.encode(), b"-m", b"editor", b"new", w, b"--demo",
                        b"--width", b"64"], capture_output=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert os.path.exists(w)


@pytest.mark.parametrize("column, value", [("x", 1e308), ("y", -2e6)])
def test_a_world_file_place_beyond_the_cli_limit_is_damage(tmp_path, small_world, column, value):
    w = tmp_path / "w.world"
    document.save_world(small_world, w)
    conn = sqlite3.connect(w)
    conn.execute(f"UPDATE scenes SET {column} = ? WHERE id = 's2'", (value,))
    conn.commit()
    conn.close()
    with pytest.raises(document.WorldFileError, match="s2.*within"):
        document.open_world(w)


def test_a_world_file_camera_height_is_the_cli_range(tmp_path, small_world):
    w = tmp_path / "w.world"
    document.save_world(small_world, w)
    conn = sqlite3.connect(w)
    conn.execute("UPDATE meta SET value = '1e-300' WHERE key = 'camera_height'")
    conn.commit()
    conn.close()
    with pytest.raises(document.WorldFileError, match="camera height"):
        document.open_world(w)


# -- 9: the first Ctrl+C stops long work ---------------------------------------------------------
def _slow_depth_model(path, size=512, layers=600):
    """A depth model that takes most of a minute a view, in many short steps as real networks
    are (onnxruntime sees the terminate flag between steps): 3×3 convolutions, 32 channels."""
    import numpy as np
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper
    rng = np.random.default_rng(0)
    inits = [numpy_helper.from_array(rng.random((32, 3, 3, 3), np.float32) / 27, "w0"),
             numpy_helper.from_array(rng.random((32, 32, 3, 3), np.float32) / 288, "w"),
             numpy_helper.from_array(np.ones(1, np.float32), "one")]
    nodes = [helper.make_node("Conv", ["pixel_values", "w0"], ["c0"], pads=[1] * 4)]
    for n in range(layers):
        nodes.append(helper.make_node("Conv", [f"c{n}", "w"], [f"c{n + 1}"], pads=[1] * 4))
    nodes += [helper.make_node("ReduceMean", [f"c{layers}"], ["m"], axes=[1], keepdims=0),
              helper.make_node("Abs", ["m"], ["a"]),
              helper.make_node("Add", ["a", "one"], ["predicted_depth"])]
    graph = helper.make_graph(
        nodes, "slow", [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT,
                                                      [1, 3, size, size])],
        [helper.make_tensor_value_info("predicted_depth", TensorProto.FLOAT, [1, size, size])],
        inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)]), path)
    return path


def test_ctrl_c_stops_a_depth_model_run_at_once(tmp_path):
    import signal
    import time
    import numpy as np
    from editor.world import images
    model = _slow_depth_model(tmp_path / "slow.onnx")
    images.save_image(tmp_path / "p.png", np.full((128, 256, 3), 90, np.uint8))
    out = tmp_path / "d.npy"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-m", "editor", "depth", str(tmp_path / "p.png"),
                          str(out), "--model", str(model)], env=env, stderr=subprocess.PIPE,
                         stdout=subprocess.DEVNULL, text=True)
    assert p.stderr.readline().startswith("depth model")  # loaded: the runs begin
    time.sleep(1.5)
    p.send_signal(signal.SIGINT)
    sent = time.monotonic()
    try:
        _, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        raise AssertionError("Ctrl+C did not stop the model run") from None
    took = time.monotonic() - sent
    assert p.returncode == 130, err
    # Not a timing test: a view's run alone takes most of a minute, and the run stopped
    # within milliseconds; 15 s leaves room for a loaded machine.
    assert took < 15, f"{took:.1f} s after Ctrl+C"
    assert "interrupted" in err and "Traceback" not in err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.png", "slow.onnx"]


# -- 10: one line, no noise from the libraries ---------------------------------------------------
def test_a_damaged_exr_is_one_line_and_no_library_output(tmp_path):
    import numpy as np
    from editor.world import depth, images
    images.save_image(tmp_path / "p.png", np.zeros((32, 64, 3), np.uint8))
    depth.save_depth(tmp_path / "good.exr", np.ones((32, 64), np.float32))
    data = bytearray((tmp_path / "good.exr").read_bytes())
    data[-60:-40] = b"\x07" * 20  # a scanline chunk's leader
    (tmp_path / "bad.exr").write_bytes(bytes(data))
    r = unroll("warp", tmp_path / "p.png", tmp_path / "o.png", "--yaw", 0, "--step", 0.3,
               "--proxy", "depth", "--depth", tmp_path / "bad.exr")
    one_line_error(r, "bad.exr", "OpenEXR")
    assert r.stdout == ""  # the bindings' own warning was on stdout, among the output
    assert not (tmp_path / "o.png").exists()


def test_what_c_libraries_and_warnings_print_is_set_aside(tmp_path):
    code = ("import os, sys, warnings\nfrom editor.base.terminal import noise, noise_set_aside\n"
            "with noise_set_aside():\n"
            "    os.write(2, b'libpng warning: iCCP\\n')\n"
            "    os.write(1, b'Warning: from C on stdout\\n')\n"
            "    warnings.warn('numpy says so')\n"
            "    print('our output')\n"
            "    print('our one line', file=sys.stderr)\n"
            "    kept = noise()\n"
            "print('after', 'iCCP' in kept, 'numpy says so' in kept)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == ["our output", "after True True"]
    assert r.stderr.splitlines() == ["our one line"]
