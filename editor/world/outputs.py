"""The one way out for files Unroll writes: images, depth, 3-D models, world files.

An output is a regular file or a name not yet taken. A FIFO would block a writer forever
(or a reader that checks what it replaces), a device such as /dev/full would be swapped
for a regular file, and a symbolic link could point anywhere, so all three are refused
before any work. The data goes to a temporary file beside the target, is fsynced and
renamed over it: a failed write leaves the old file, or none.
"""

from __future__ import annotations

import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from ..base.errors import BadInput


class OutputError(BadInput, OSError):
    """An output path Unroll will not write; the message names it and says why."""

    def __init__(self, path, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)


def output_problem(path) -> str | None:
    """Why `path` cannot be written as a file (None when it can: missing or regular)."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return None
    except OSError as exc:
        return f"cannot be written ({exc.strerror or exc})"
    except ValueError:
        return "is not a usable file name (it contains a NUL character)"
    if stat.S_ISLNK(mode):
        return "is a symbolic link; write to the file it points to instead"
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    if not stat.S_ISREG(mode):
        return "is not a regular file (a FIFO, device or socket); refusing to replace it"
    return None


def check_output(path) -> Path:
    """`path` as a Path, or OutputError when it is not a file Unroll may (re)write."""
    if problem := output_problem(path):
        raise OutputError(path, problem)
    return Path(path)


def temp_prefix(target: Path) -> str:
    """Temporary names beside `target` carry our pid, so a later run can tell the leftovers
    of a killed write (whose process is gone) from a running one's."""
    return f".{target.name}.tmp-{os.getpid()}-"


@contextmanager
def replacing(path) -> Iterator[Path]:
    """A temporary path beside `path` for a writer that wants a file name; on success it is
    fsynced and renamed over `path`, on any failure removed."""
    target = check_output(path)
    fd, name = tempfile.mkstemp(prefix=temp_prefix(target), dir=target.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 is for temporaries, not for what users share
        check_output(target)  # it may have become a link or FIFO while we worked
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path, data: bytes) -> None:
    """`data` as the file `path`, atomically (see `replacing`)."""
    with replacing(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
