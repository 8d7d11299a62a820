"""Where the shipped resources are: the package editor.resources (the repository's
resources/ folder, mapped in setup.py), found through importlib.resources, so a wheel, a
`--user` or `--target` install, a relocated environment and a zip import all find them."""

from __future__ import annotations

import atexit
import importlib.resources
import shutil
import stat
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from importlib.abc import Traversable  # importlib.resources.abc from Python 3.11 on

# A checkout put on sys.path without being installed has no package editor.resources.
_CHECKOUT = Path(__file__).resolve().parents[2] / "resources"  # editor/base/paths.py


def resource(name: str) -> Path:
    """The shipped file `name` ("restorer.onnx", "web/unroll-viewer.js") as a real file:
    onnxruntime and Qt open paths, and a model's metadata is read from beside it."""
    return _root().joinpath(*name.split("/"))


@lru_cache(maxsize=1)
def _root() -> Path:
    try:
        files = importlib.resources.files("editor.resources")
    except ModuleNotFoundError:
        return _CHECKOUT
    if isinstance(files, Path):  # installed on the file system: the files themselves
        return files
    # Inside a zip: one copy of the whole tree (2.4 MB), so files that go together — a
    # model and its .json — stay beside each other; removed when the process ends.
    folder = Path(tempfile.mkdtemp(prefix="unroll-resources-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    _copy_tree(files, folder)
    return folder


def _copy_tree(source: Traversable, target: Path) -> None:
    for entry in source.iterdir():
        if entry.is_dir():
            (target / entry.name).mkdir()
            _copy_tree(entry, target / entry.name)
        elif not entry.name.endswith((".py", ".pyc")):
            (target / entry.name).write_bytes(entry.read_bytes())


def file_problem(path, empty_ok: bool = True) -> str | None:
    """Why `path` cannot be read as a file (None if it can): it is missing, a folder, or
    not a regular file — a FIFO or a device would block or never end, so they are refused
    before anything opens them — or, unless `empty_ok`, empty."""
    try:
        st = Path(path).stat()
        mode = st.st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:  # a name too long, a loop of links, no permission
        return f"cannot be read ({exc.strerror or exc})"
    except ValueError:
        return "is not a usable file name (it contains a NUL character)"
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    if not stat.S_ISREG(mode):
        return "is not a regular file (a FIFO, device or socket)"
    if not empty_ok and st.st_size == 0:
        return "the file is empty"
    return None
