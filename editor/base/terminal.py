"""Text from data (ids, titles, a request line from the network) made safe to print on a
terminal (pure Python)."""

import contextlib
import os
import sys
import unicodedata


def printable(text: str) -> str:
    """One line with no terminal control: control characters (ESC, BEL, NUL, newlines…)
    are shown as escapes, never sent to the terminal."""
    return "".join(c if unicodedata.category(c)[0] != "C" else repr(c)[1:-1] for c in text)


_noise: list = []  # the file that holds what C libraries wrote, while `noise_set_aside` runs


@contextlib.contextmanager
def noise_set_aside():
    """A user sees Unroll's one line, not what libraries print: C libraries (OpenEXR, libpng,
    onnxruntime) write warnings straight to file descriptors 1 and 2 (OpenEXR's binding
    even puts them among a command's output on stdout), and Python warnings come with
    source lines. Meanwhile both descriptors go to an unlinked temporary file and
    `sys.stdout`/`sys.stderr` to the terminal, warnings to that file too; `noise()` gives
    it back for a crash log."""
    import tempfile
    import warnings
    names = {1: "stdout", 2: "stderr"}
    for name in names.values():
        getattr(sys, name).flush()
    with tempfile.TemporaryFile() as sink:
        real = {fd: os.dup(fd) for fd in names}
        # A Python stream on the descriptor itself now writes to the terminal's copy; one
        # that is not (a test's capture, a StringIO) never saw the libraries' output.
        moved = {fd: getattr(sys, name) for fd, name in names.items()
                 if _fileno(getattr(sys, name)) == fd}
        for fd in names:
            os.dup2(sink.fileno(), fd)
        for fd, stream in moved.items():
            setattr(sys, names[fd], open(real[fd], "w", encoding=stream.encoding or "utf-8",
                                         errors="backslashreplace", buffering=1,
                                         closefd=False))
        saved_show = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            os.write(2, warnings.formatwarning(message, category, filename, lineno,
                                               line).encode("utf-8", "backslashreplace"))
        warnings.showwarning = show
        _noise.append(sink)
        try:
            yield
        finally:
            _noise.remove(sink)
            warnings.showwarning = saved_show
            _flush_c_streams()  # C's buffered stdout (C++'s std::cout) still holds some
            for fd, stream in moved.items():
                ours = getattr(sys, names[fd])
                try:
                    ours.flush()
                except OSError:  # a reader that went away (`| head`): nothing more to say
                    pass
                setattr(sys, names[fd], stream)
                ours.close()
            for fd, copy in real.items():
                os.dup2(copy, fd)
                os.close(copy)


def _fileno(stream) -> int | None:
    try:
        return stream.fileno()
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError
        return None


def _flush_c_streams() -> None:
    import ctypes
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to ask (not on this platform)
        pass


def noise() -> str:
    """What libraries wrote while `noise_set_aside` ran (empty outside it), for a crash log."""
    if not _noise:
        return ""
    sink = _noise[-1]
    with open(sink.fileno(), "rb", closefd=False) as f:
        f.seek(0)
        return f.read(1 << 20).decode("utf-8", "backslashreplace")
