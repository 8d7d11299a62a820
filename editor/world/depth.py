"""Per-scene depth: files in and out, the world file's encoding, completing holes (no Qt).

A depth map is the Euclidean distance from the scene's viewpoint along each pixel's ray,
in world units (the unit of `step` and camera height), float32 H×W, `inf` for the sky.
Files: `.npy` (float32 H×W) and `.exr` (through the OpenEXR project's own Python
bindings — the OpenCV wheels are built without OpenEXR — as Blender writes a depth pass: the
channel named Z or …Depth…, else the only or first one). A depth of another 2:1 size is resized to the panorama's
(nearest, so silhouettes stay sharp); NaN, values ≤ 0 or another shape are refused with a
one-line error naming the file. The size comes from the file's header and is checked before
anything is allocated: an empty file or array, more pixels than an image may have
(PIXEL_LIMIT) or a header promising more data than the file holds are refused the same way.
In a world file depth is a 16-bit PNG of log2 distance over 2^-10 … 2^17 (relative error
≤ 0.015 %), 65535 for infinity.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import cv2
import numpy as np

from .. import PIXEL_LIMIT
from ..base.errors import BadInput
from .outputs import replacing
from ..base.paths import file_problem

ORIGINS = ("exact", "estimated", "carried", "proxy")
LOG_MIN, LOG_MAX = -10.0, 17.0
INFINITY_CODE = 65535
SUFFIXES = (".npy", ".exr")


class DepthFileError(BadInput, ValueError):
    """A depth file that cannot be used; the message names the file and the problem."""


def load_depth(path, shape) -> np.ndarray:
    """The depth in `path` for a panorama of `shape` (H, W, …)."""
    path = Path(path)
    if problem := file_problem(path, empty_ok=False):
        raise DepthFileError(f"{path}: {problem}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        depth = _read_npy(path)
    elif suffix == ".exr":
        depth = _read_exr(path)
    else:
        raise DepthFileError(f"{path}: depth must be a .npy or .exr file")
    return check(depth, shape, str(path))


def _shape_problem(shape, dtype: np.dtype) -> str | None:
    """What is wrong with a depth of `shape` and `dtype` before it is even read (None: fine)."""
    if len(shape) != 2 or dtype.kind not in "fiu":
        return f"depth must be a 2-D array of numbers, got shape {tuple(shape)} of {dtype}"
    h, w = (int(n) for n in shape)
    if h < 1 or w < 1:
        return f"depth is {w}×{h}: empty"
    if h * w > PIXEL_LIMIT:
        return (f"depth is {w}×{h} ({h * w / 1e6:.0f} Mpx), above the limit of "
                f"{PIXEL_LIMIT / 1e6:.0f} Mpx")
    return None


def _read_npy(path: Path) -> np.ndarray:
    """The array of a .npy file, its header checked before memory is allocated for it."""
    from numpy.lib import format as npy
    try:
        with open(path, "rb") as f:
            version = npy.read_magic(f)
            # Version 3 differs from 2 only in allowing UTF-8 field names (not numbers).
            read = {(1, 0): npy.read_array_header_1_0, (2, 0): npy.read_array_header_2_0,
                    (3, 0): npy.read_array_header_2_0}.get(version)
            if read is None:
                raise DepthFileError(f"{path}: NumPy file format {version} is not supported")
            shape, _, dtype = read(f)
            problem = _shape_problem(shape, dtype)
            if problem:
                raise DepthFileError(f"{path}: {problem}")
            have = os.fstat(f.fileno()).st_size - f.tell()
            need = int(np.prod(shape)) * dtype.itemsize
            if have < need:
                raise DepthFileError(f"{path}: truncated: its header says {shape[1]}×{shape[0]}"
                                     f" of {dtype} ({need} bytes) and {have} bytes follow")
            f.seek(0)
            return np.load(f, allow_pickle=False)
    except DepthFileError:
        raise
    except (OSError, ValueError, EOFError) as exc:
        raise DepthFileError(f"{path}: not a NumPy array file ({exc})") from None


def _read_exr(path: Path) -> np.ndarray:
    # The bindings print what went wrong on sys.stdout, among a command's output, and raise
    # a vaguer error: what they said becomes the error's reason instead.
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        try:
            return _read_exr_channel(path)
        except DepthFileError:
            raise
        except Exception as exc:  # noqa: BLE001 — the bindings raise RuntimeError and others
            reason = said.getvalue().strip().splitlines()[-1:] or [str(exc)]
            reason[0] = reason[0].removeprefix("Warning: ")
            raise DepthFileError(f"{path}: not an OpenEXR image Unroll can read "
                                 f"({reason[0]})") from None


def _read_exr_channel(path: Path) -> np.ndarray:
    import OpenEXR
    with OpenEXR.File(str(path), header_only=True) as f:
        (x0, y0), (x1, y1) = f.header()["dataWindow"]
    problem = _shape_problem((int(y1) - int(y0) + 1, int(x1) - int(x0) + 1),
                             np.dtype(np.float32))
    if problem:
        raise DepthFileError(f"{path}: {problem}")
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        names = list(channels)
        wanted = [n for n in names if n.split(".")[-1] in ("Z", "z")
                  or "depth" in n.lower()] or names
        if not wanted:
            raise DepthFileError(f"{path}: the OpenEXR image has no channels")
        pixels = np.asarray(channels[wanted[0]].pixels)
    return pixels[..., 0] if pixels.ndim == 3 else pixels


def check(depth, shape, what: str) -> np.ndarray:
    """Validate (and resize, from another 2:1 size) a depth map for a panorama of `shape`."""
    depth = np.asarray(depth)
    problem = _shape_problem(depth.shape, depth.dtype)
    if problem:
        raise DepthFileError(f"{what}: {problem}")
    h, w = shape[:2]
    if depth.shape != (h, w):
        dh, dw = depth.shape
        if dw != 2 * dh:
            raise DepthFileError(f"{what}: depth is {dw}×{dh}, the panorama {w}×{h} (a depth "
                                 "of another size must be 2:1 too)")
        depth = cv2.resize(depth.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    depth = depth.astype(np.float32)
    if np.isnan(depth).any():
        raise DepthFileError(f"{what}: depth contains NaN")
    if (depth <= 0).any():
        raise DepthFileError(f"{what}: depth has values ≤ 0 (distances must be positive)")
    return depth


def save_depth(path, depth: np.ndarray) -> None:
    """Write `depth` as .npy (float32) or .exr."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".exr"):
        raise DepthFileError(f"{path}: depth must be written as .npy or .exr")
    with replacing(path) as tmp:
        if suffix == ".npy":
            with open(tmp, "wb") as f:  # a file object: np.save would add ".npy" to a name
                np.save(f, depth.astype(np.float32))
        else:
            import OpenEXR
            header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            with OpenEXR.File(header, {"Z": depth.astype(np.float32)}) as exr:
                exr.write(str(tmp))


def encode(depth: np.ndarray) -> bytes:
    """16-bit PNG of log2 distance; 65535 = infinity."""
    finite = np.isfinite(depth)
    scale = (INFINITY_CODE - 1) / (LOG_MAX - LOG_MIN)
    level = (np.log2(np.clip(np.where(finite, depth, 1.0), 2.0 ** LOG_MIN, 2.0 ** LOG_MAX))
             - LOG_MIN) * scale
    code = np.where(finite, np.rint(level), INFINITY_CODE).astype(np.uint16)
    ok, buf = cv2.imencode(".png", code)
    if not ok:
        raise ValueError("depth encoding failed")
    return buf.tobytes()


def decode(data: bytes) -> np.ndarray | None:
    code = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if code is None or code.dtype != np.uint16 or code.ndim != 2:
        return None
    scale = (LOG_MAX - LOG_MIN) / (INFINITY_CODE - 1)
    depth = np.exp2(code.astype(np.float32) * np.float32(scale) + np.float32(LOG_MIN))
    depth[code == INFINITY_CODE] = np.inf
    return depth


# Depth inside holes, from their far side: geometry's, kept here too for callers.
from ..geometry.holes import SKY_KEY, complete_holes  # noqa: E402,F401
