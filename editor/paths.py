"""Where the shipped resources are: the checkout's resources/ or, for a wheel install,
the data files under sys.prefix/share/unroll (see pyproject's data-files)."""

import stat
import sys
from pathlib import Path


def resource(name: str) -> Path:
    for base in (Path(__file__).resolve().parent.parent / "resources",
                 Path(sys.prefix) / "share" / "unroll"):
        if (base / name).exists():
            return base / name
    return Path(__file__).resolve().parent.parent / "resources" / name


def file_problem(path) -> str | None:
    """Why `path` cannot be read as a file (None if it can): it is missing, a folder, or
    not a regular file — a FIFO or a device would block or never end, so they are refused
    before anything opens them."""
    try:
        mode = Path(path).stat().st_mode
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
    return None
