"""Unroll's exceptions: one root, a few kinds (pure Python; imports nothing of Unroll).

Every failure Unroll reports to a user is an `UnrollError`, one line naming what and why:
the command line prints it with exit status 1, the editor shows it in a dialog. Anything
else that escapes is a bug in Unroll (the command line says so, exit status 70), never
"bad input" or "a damaged file".

The kinds are below; the specific classes live beside the code that raises them, each
under one kind (`ImageLoadError` in images.py is a `BadInput`, `PlaceTaken` in spawn.py a
`WorldError`, …). Some are also a `ValueError`, `RuntimeError` or `OSError`, as they were
before the tree, because code that catches those (ours, and libraries' such as json5,
which turns a ValueError raised in its hooks into its own) must keep seeing them.

`Cancelled` stands apart: a stop the user asked for is not a failure.
"""

from __future__ import annotations

from pathlib import Path


class UnrollError(Exception):
    """A failure Unroll reports as one line naming what and why."""


class BadInput(UnrollError):
    """A file or argument Unroll cannot use: an image, a depth file, a warp parameter, an
    output path, a command-line option."""


class WorldError(UnrollError, ValueError):
    """An operation the world does not allow (an unknown scene, a duplicate id, a taken
    place, a spawn from a scene without a panorama, ...)."""


class WorldFileError(UnrollError):
    """A world file that cannot be opened or saved (not a world, damaged, from a newer
    Unroll, locked by another writer); the message names the file and the problem."""

    def __init__(self, path, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path, self.problem = Path(path), problem


class RestoreError(UnrollError, RuntimeError):
    """A model or restoration backend that cannot run (missing, not a model Unroll knows,
    failing)."""


class TourError(UnrollError):
    """A tour or 3-D file that cannot be exported, or a tour that cannot be imported."""


class ServeError(UnrollError):
    """A bundle that cannot be served, or a port that cannot be had."""


class Cancelled(Exception):
    """The caller asked a job to stop; nothing it would have produced exists."""
