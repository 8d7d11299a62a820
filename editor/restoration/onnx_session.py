"""Opening and running a user's ONNX file: the one way Unroll makes an onnxruntime session.

Every model Unroll loads — a depth model, the learned restorer or a user's model of its
contract, each part of a diffusion folder — goes through `make_session`. Before onnxruntime
sees the file, every tensor that keeps its data in another file (ONNX "external data") is
found and its location checked: no absolute path, no `..`, nothing that resolves (through a
symlink) outside the model's folder, and the target must exist and be a regular file.
onnxruntime ≥ 1.24.1 refuses such locations itself; this check holds with any version and
names the tensor. The locations are read with a small protobuf reader of our own (the onnx
package is not a dependency), walking every place onnx.proto lets a tensor sit: the graph's
initializers (dense and sparse), node attributes, subgraphs, functions and training info;
a file that names a location and does not parse is refused. Custom-op libraries are never
registered.

`run_model` turns onnxruntime's run-time failures and running out of memory into a
RestoreError naming the model file (the CLI's one line, exit 1).
"""

from __future__ import annotations

import contextlib
import mmap
import os
import threading
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

from ..base import interrupts
from ..base.paths import file_problem
from .restore import Cancelled, RestoreError

PREFERRED_PROVIDERS = ("CUDAExecutionProvider", "DmlExecutionProvider",
                       "CoreMLExecutionProvider")


class ModelContractError(RestoreError):
    """A model file that fits none of the contracts, fails its checksum, or that onnxruntime
    must not or cannot open."""


# -- external data -----------------------------------------------------------------------------
# Where a TensorProto can sit, as (message → {field number: embedded message}), from onnx.proto.
_NESTED = {
    "model": {7: "graph", 20: "training", 25: "function"},
    "training": {1: "graph", 2: "graph"},
    "function": {7: "node", 11: "attribute"},
    "graph": {1: "node", 5: "tensor", 15: "sparse"},
    "node": {5: "attribute"},
    "attribute": {5: "tensor", 6: "graph", 10: "tensor", 11: "graph", 22: "sparse",
                  23: "sparse"},
    "sparse": {1: "tensor", 2: "tensor"},
}
_TENSOR_NAME, _EXTERNAL_DATA = 8, 13   # TensorProto fields; an entry is key = 1, value = 2


def _varint(buf, i: int, end: int) -> tuple[int, int]:
    if i < end and buf[i] < 0x80:  # most are one byte: the fast path
        return buf[i], i + 1
    value = shift = 0
    while True:
        if i >= end or shift > 63:
            raise ValueError("a truncated number")
        byte = buf[i]
        i += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i
        shift += 7


def _fields(buf, start: int, end: int, wanted):
    """(field number, start, end) of each length-delimited field of the message in
    buf[start:end] whose number is in `wanted`; the others, and numbers and fixed-size
    fields, are skipped."""
    i = start
    while i < end:
        key, i = _varint(buf, i, end)
        wire = key & 7
        if wire == 2:
            size, i = _varint(buf, i, end)
            if i + size > end:
                raise ValueError("a field runs past the end of its message")
            if key >> 3 in wanted:
                yield key >> 3, i, i + size
            i += size
        elif wire == 0:
            _, i = _varint(buf, i, end)
        elif wire in (1, 5):
            i += 8 if wire == 1 else 4
            if i > end:
                raise ValueError("a field runs past the end of its message")
        else:  # groups: no ONNX message has them
            raise ValueError(f"protobuf wire type {wire}")


def external_locations(buf) -> list[tuple[str, str]]:
    """(tensor name, location) for every external-data location in the bytes of an ONNX
    file (a ValueError if they are not a protobuf message)."""
    found: list[tuple[str, str]] = []
    if buf.find(b"location") < 0:  # the key is stored as these bytes: no external data
        return found
    todo = [("model", 0, len(buf))]
    while todo:  # a list, not recursion: subgraphs may nest arbitrarily deep
        kind, start, end = todo.pop()
        nested = _NESTED.get(kind, {})
        if kind != "tensor":
            todo += [(nested[n], a, b) for n, a, b in _fields(buf, start, end, nested)]
            continue
        name, locations = "", []
        for number, a, b in _fields(buf, start, end, (_TENSOR_NAME, _EXTERNAL_DATA)):
            if number == _TENSOR_NAME:
                name = bytes(buf[a:b]).decode("utf-8", "replace")
                continue
            entry = [(n, bytes(buf[x:y])) for n, x, y in _fields(buf, a, b, (1, 2))]
            if (1, b"location") in entry:  # every value: protobuf keeps the last one
                locations += [os.fsdecode(v) for n, v in entry if n == 2]
        found += [(name, location) for location in locations]
    return found


def _location_problem(folder: Path, location: str) -> str | None:
    """Why an external-data location must not be read (None when it may)."""
    if not location:
        return "an empty location"
    if PurePosixPath(location).is_absolute() or PureWindowsPath(location).anchor:
        return "an absolute path"
    if ".." in PurePosixPath(location).parts or ".." in PureWindowsPath(location).parts:
        return "a path with '..'"
    try:
        target = (folder / location).resolve()  # follows symlinks
    except (OSError, RuntimeError, ValueError) as exc:
        return f"cannot be resolved ({exc})"
    if not target.is_relative_to(folder):
        return f"leads outside the model's folder (to {target})"
    return file_problem(target)


def check_external_data(path: Path) -> None:
    """Refuse a model whose external data could be read from outside its folder."""
    try:
        with open(path, "rb") as f:
            if os.fstat(f.fileno()).st_size == 0:
                raise ModelContractError(f"{path}: the file is empty")
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                found = external_locations(buf)
    except OSError as exc:
        raise ModelContractError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise ModelContractError(f"{path}: not an ONNX model (unreadable as protobuf: {exc})") \
            from None
    folder = path.parent.resolve()
    for tensor, location in found:
        problem = _location_problem(folder, location)
        if problem:
            raise ModelContractError(
                f"{path}: tensor {tensor!r} keeps its data in {location!r}: {problem}; "
                "external data must be a file inside the model's folder")


# -- sessions ----------------------------------------------------------------------------------
def available_providers() -> list[str]:
    import onnxruntime as ort
    have = set(ort.get_available_providers())
    return [p for p in PREFERRED_PROVIDERS if p in have] + ["CPUExecutionProvider"]


def _session_options():
    import onnxruntime as ort
    so = ort.SessionOptions()
    # A grow's worker process gets its share of the cores (UNROLL_THREADS), not all of them.
    so.intra_op_num_threads = int(os.environ.get("UNROLL_THREADS") or 0) or os.cpu_count() or 2
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # no idle spinning
    # Fatal only: a failure reaches the user as our one line; onnxruntime's own log of it
    # (and of its graph clean-ups) would add lines around it.
    so.log_severity_level = 4
    return so


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def make_session(path) -> Any:
    """An InferenceSession on the best provider, falling back to CPU, once the file and its
    external data are checked. By path, no custom ops."""
    import onnxruntime as ort
    path = Path(path)
    problem = file_problem(path)
    if problem:
        raise ModelContractError(f"{path}: {problem}")
    check_external_data(path)
    providers = available_providers()
    try:
        return ort.InferenceSession(str(path), _session_options(), providers=providers)
    except Exception as exc:  # noqa: BLE001 — a GPU provider can fail at creation
        if providers == ["CPUExecutionProvider"]:
            raise ModelContractError(f"{path}: onnxruntime cannot load it ({_one_line(exc)})") \
                from None
    try:
        return ort.InferenceSession(str(path), _session_options(),
                                    providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001
        raise ModelContractError(f"{path}: onnxruntime cannot load it ({_one_line(exc)})") \
                from None


# -- runs --------------------------------------------------------------------------------------
def _onnxruntime_errors() -> tuple[type[BaseException], ...]:
    """onnxruntime's exceptions (Fail, InvalidArgument, RuntimeException, …), whatever the
    version names; RuntimeError for the binding's own checks of a model's outputs."""
    from onnxruntime.capi import onnxruntime_pybind11_state as state
    return tuple(c for c in vars(state).values()
                 if isinstance(c, type) and issubclass(c, Exception)) + (RuntimeError,)


def run_model(session, path, names, feeds, cancel=None) -> list:
    """`session.run`, stopped early by `cancel()` (Cancelled) or Ctrl+C (KeyboardInterrupt);
    its failures a RestoreError naming the model file."""
    import onnxruntime as ort
    options = ort.RunOptions()
    with terminate_on(cancel, options):
        try:
            return session.run(names, feeds, options)
        except MemoryError:
            raise RestoreError(f"{path}: out of memory running the model") from None
        except _onnxruntime_errors() as exc:
            interrupts.check_interrupt()  # the run was ended by Ctrl+C
            if cancel is not None and cancel():
                raise Cancelled() from None
            raise RestoreError(f"{path}: inference failed ({_one_line(exc)})") from None


@contextlib.contextmanager
def terminate_on(cancel, run_options):
    """Set `run_options.terminate` as soon as `cancel()` turns true or Ctrl+C is pressed
    (polled every 20 ms)."""
    if cancel is None and not interrupts.watching():
        yield
        return
    stop = threading.Event()

    def watch():
        while not stop.wait(0.02):
            if interrupts.interrupted() or (cancel is not None and cancel()):
                run_options.terminate = True
                return
    t = threading.Thread(target=watch, daemon=True, name="onnx-cancel")
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join()

