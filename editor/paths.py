"""Where the shipped resources are: the checkout's resources/ or, for a wheel install,
the data files under sys.prefix/share/unroll (see pyproject's data-files)."""

import sys
from pathlib import Path


def resource(name: str) -> Path:
    for base in (Path(__file__).resolve().parent.parent / "resources",
                 Path(sys.prefix) / "share" / "unroll"):
        if (base / name).exists():
            return base / name
    return Path(__file__).resolve().parent.parent / "resources" / name
