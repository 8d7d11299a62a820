"""One writer at a time: an OS-level lock beside a world file (pure Python, POSIX).

A process that changes a world (the editor while the world is open, `unroll spawn` and
`grow` for their whole read–modify–write) holds an exclusive `flock` on `.NAME.world.lock`
next to the file. A second writer waits a bounded time, then fails naming the holder,
whose pid, host and program are written into the lock file. The lock lives on a file of
its own, never on the world file: SQLite keeps POSIX locks on that one, and a second
handle on it could drop them (sqlite.org/howtocorrupt.html). The kernel releases a dead
holder's lock, so a lock file left by a crash is never in the way.
"""

from __future__ import annotations

import json
import os
import math
import socket
import stat
import sys
import time
from pathlib import Path

from ..base.errors import WorldFileError

try:
    import fcntl
except ImportError:  # Windows: no flock; SQLite's own locking and the save check remain
    fcntl = None  # type: ignore[assignment]

DEFAULT_TIMEOUT = 10.0
MAX_TIMEOUT = 3600.0


class WorldLockedError(WorldFileError):
    """Another process is changing the world file; `holder` describes it."""

    def __init__(self, path, holder: str, waited: float):
        super().__init__(path, f"is being changed by {holder}"
                         + (f"; waited {waited:g} s" if waited else ""))
        self.holder = holder


class LockFileError(WorldFileError):
    """The lock file is not a plain file of ours (a symlink, a folder, a FIFO…)."""


def lock_timeout() -> float:
    """Seconds a writer waits for another one: $UNROLL_LOCK_TIMEOUT (0 to 3600), else 10."""
    try:
        value = float(os.environ.get("UNROLL_LOCK_TIMEOUT", DEFAULT_TIMEOUT))
    except ValueError:
        return DEFAULT_TIMEOUT
    return min(max(value, 0.0), MAX_TIMEOUT) if math.isfinite(value) else DEFAULT_TIMEOUT


def lock_path(world_path: Path) -> Path:
    """The lock of the file itself: symlinks and relative names resolve to one lock."""
    real = Path(world_path).resolve()
    return real.with_name(f".{real.name}.lock")


def _describe(raw: str) -> str:
    try:
        info = json.loads(raw)
        return (f"{info['program']} (pid {int(info['pid'])} on {info['host']}, "
                f"since {info['since']})")
    except (ValueError, KeyError, TypeError):
        return "another process"


class WorldLock:
    """An exclusive lock on one world file, held until `release`."""

    def __init__(self, world_path, program: str | None = None):
        self.world_path = Path(world_path)  # as given: errors name the file as the user did
        self.path = lock_path(self.world_path)
        self.program = program or Path(sys.argv[0]).name or "unroll"
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self, timeout: float | None = None) -> "WorldLock":
        """Take the lock, waiting up to `timeout` seconds (None: `lock_timeout()`), then
        WorldLockedError naming who has it; LockFileError when the lock file is not a
        plain file, OSError when it cannot be made (a read-only folder)."""
        if fcntl is None or self._fd is not None:
            return self
        wait = lock_timeout() if timeout is None else timeout
        deadline = time.monotonic() + wait
        while True:
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 4096, 0).decode("utf-8", "replace")
                os.close(fd)
                if time.monotonic() >= deadline:
                    raise WorldLockedError(self.world_path, _describe(holder), wait) from None
                time.sleep(0.05)
                continue
            except BaseException:
                os.close(fd)
                raise
            # A holder that released unlinks the file: if ours was unlinked meanwhile, the
            # lock we got guards nothing, so take the new file's instead.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            self._fd = fd
            info = {"program": self.program, "pid": os.getpid(), "host": socket.gethostname(),
                    "since": time.strftime("%Y-%m-%d %H:%M:%S")}
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, json.dumps(info).encode(), 0)
            except OSError:
                pass  # the lock holds without its note (a full disk)
            return self

    def _open(self) -> int:
        # Never through a symlink (a planted `.x.world.lock -> ~/.bashrc` would be truncated),
        # never anything but a regular file.
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(self.path, flags | os.O_NONBLOCK, 0o644)
        except OSError:
            if os.path.islink(self.path) or os.path.isdir(self.path):
                raise LockFileError(self.world_path, f"the lock file {self.path} is not a "
                                    "plain file; remove it") from None
            raise
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise LockFileError(self.world_path, f"the lock file {self.path} is not a plain "
                                "file; remove it")
        return fd

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.path)  # while still holding it: waiters re-check the inode
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None
