"""Crash recovery files: where autosaves go and how they are found again. No Qt.

Each editing session autosaves into its own `<session>.world` in the recovery
folder, beside a small JSON note naming the file it belongs to. A clean exit
deletes both; whatever is left at the next start is from a crash and is
offered for recovery.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path


def recovery_dir() -> Path:
    base = os.environ.get("UNROLL_RECOVERY_DIR")
    if base:
        return Path(base)
    data = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local",
                                                            "share")
    return Path(data) / "unroll" / "recovery"


@dataclass(frozen=True)
class RecoveryFile:
    world: Path
    note: Path
    original: str | None
    title: str
    saved_at: float
    original_version: int | None = None  # the original's change counter when last in step


class RecoverySlot:
    """This session's recovery file."""

    def __init__(self, folder: Path | None = None):
        self.folder = folder or recovery_dir()
        self.session = f"{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:8]}-{os.getpid()}"
        self.world_path = self.folder / f"{self.session}.world"
        self.note_path = self.folder / f"{self.session}.json"

    def write_note(self, original: str | None, title: str,
                   original_version: int | None = None) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.note_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps({"original": original, "title": title, "saved_at": time.time(),
                                   "pid": os.getpid(), "original_version": original_version}))
        os.replace(tmp, self.note_path)

    def discard(self) -> None:
        for p in (self.world_path, self.note_path,
                  self.world_path.with_name(self.world_path.name + "-journal")):
            try:
                p.unlink()
            except FileNotFoundError:
                pass


def _alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except (OSError, ValueError, TypeError):
        return False
    return True


def find_recoverable(folder: Path | None = None, exclude: Path | None = None) -> list[RecoveryFile]:
    """Recovery files left by sessions that are no longer running, newest first."""
    folder = folder or recovery_dir()
    found = []
    for note in folder.glob("*.json") if folder.is_dir() else []:
        world = note.with_suffix(".world")
        if world == exclude or not world.is_file():
            continue
        try:
            info = json.loads(note.read_text())
        except (OSError, ValueError):
            continue
        if info.get("pid") != os.getpid() and _alive(info.get("pid")):
            continue  # another editor is still running and owns it
        version = info.get("original_version")
        found.append(RecoveryFile(world, note, info.get("original"), str(info.get("title", "")),
                                  float(info.get("saved_at", world.stat().st_mtime)),
                                  version if isinstance(version, int) else None))
    return sorted(found, key=lambda r: -r.saved_at)
