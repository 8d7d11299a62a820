"""Ctrl+C that stops work running in C (an ONNX model's run) at once.

Python runs its SIGINT handler only between bytecodes, so while the main thread waits in
onnxruntime a Ctrl+C is seen when the run ends, seconds later. `signal.set_wakeup_fd`
makes the C-level handler write the signal's number to a pipe at once; a watcher thread
reads it and raises a flag that every model run polls (through `RunOptions.terminate`),
so the run ends within milliseconds and the KeyboardInterrupt follows as usual: temporary
files are removed and transactions rolled back on the way out (exit status 130).
"""

from __future__ import annotations

import os
import signal
import threading

_interrupted = threading.Event()
_installed = False


def install() -> None:
    """Watch for Ctrl+C (from the main thread, once per process; the CLI calls it)."""
    global _installed
    if _installed or threading.current_thread() is not threading.main_thread():
        return
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)
    try:
        signal.set_wakeup_fd(write_end, warn_on_full_buffer=False)
    except ValueError:  # not the main thread of the main interpreter
        os.close(read_end)
        os.close(write_end)
        return
    _installed = True

    def watch() -> None:
        while True:
            try:
                data = os.read(read_end, 64)
            except OSError:
                return
            if not data:
                return
            if signal.SIGINT in data:
                _interrupted.set()

    threading.Thread(target=watch, daemon=True, name="unroll-interrupt-watch").start()


def watching() -> bool:
    """Whether Ctrl+C is watched for in this process (in the CLI, not in the editor)."""
    return _installed


def interrupted() -> bool:
    """True once Ctrl+C was pressed (the KeyboardInterrupt may not have been raised yet)."""
    return _interrupted.is_set()


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if Ctrl+C was pressed: a model run that was made to stop by
    it ends as an interruption, not as a failed run."""
    if _interrupted.is_set():
        raise KeyboardInterrupt
