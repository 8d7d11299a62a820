"""Images in and out: validated panorama import, lossless encoding, thumbnails.

Untrusted files are probed with Pillow first (size from the header, before any
pixel is decoded), then decoded by Pillow, which reports truncated and damaged
files as errors instead of returning half an image. Documented conversions:
grayscale, palette, CMYK and 16-bit images become 8-bit BGR; alpha is dropped
(transparent pixels keep their colour); a panorama within 1 % of 2:1 is resized
to exactly 2:1. Anything else that is not 2:1 is refused.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

from .. import PIXEL_LIMIT  # sets OpenCV's decoder limit before cv2 is imported
from ..base.errors import BadInput
from .image_data import missing_data
from .outputs import OutputError, check_output, write_bytes
from ..base.paths import file_problem

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

# Our own size check (`check_size`, from the header) runs before any decode and names the
# file; Pillow's bomb check would fire first with a vaguer message, so it is switched off.
Image.MAX_IMAGE_PIXELS = None
THUMBNAIL_WIDTH = 256
PNG_LEVEL = 1  # fast: a 2048×1024 panorama encodes in ~60 ms; level 6 is 3× slower for 25 % less
ASPECT_TOLERANCE = 0.01


class ImageLoadError(BadInput, ValueError):
    """A file could not be used as a panorama; the message names the file and the problem."""


def probe(path: str | os.PathLike) -> tuple[int, int, str]:
    """(width, height, format) from the file header, without decoding pixels."""
    path = Path(path)
    if problem := file_problem(path, empty_ok=False):
        raise ImageLoadError(f"{path}: {problem}")
    try:
        with Image.open(path) as im:
            return im.width, im.height, im.format or "?"
    except UnidentifiedImageError as exc:
        raise ImageLoadError(f"{path}: not an image Unroll can read ({exc})") from None
    except OSError as exc:
        raise ImageLoadError(f"{path}: cannot read the image header ({exc})") from None


def check_size(path, width: int, height: int, max_pixels: int = PIXEL_LIMIT) -> bool:
    """Validate a panorama size; returns True when a small resize to 2:1 is needed."""
    if width < 2 or height < 1:
        raise ImageLoadError(f"{path}: the image is {width}×{height}, too small for a panorama")
    if width * height > max_pixels:
        raise ImageLoadError(f"{path}: the image is {width}×{height} "
                             f"({width * height / 1e6:.0f} Mpx), above the limit of "
                             f"{max_pixels / 1e6:.0f} Mpx")
    if width == 2 * height:
        return False
    if abs(width - 2 * height) <= ASPECT_TOLERANCE * width:
        return True
    raise ImageLoadError(f"{path}: the image is {width}×{height}; an equirectangular panorama "
                         f"is twice as wide as high (2:1)")


def load_panorama(path: str | os.PathLike, max_pixels: int = PIXEL_LIMIT) -> np.ndarray:
    """Read a file as an 8-bit BGR H×2H panorama, or raise ImageLoadError."""
    width, height, fmt = probe(path)
    needs_resize = check_size(path, width, height, max_pixels)
    check_data(path, fmt, width, height)
    array = _decode(path)
    if needs_resize:
        h = round((array.shape[1] / 2 + array.shape[0]) / 2)
        array = cv2.resize(array, (2 * h, h), interpolation=cv2.INTER_AREA)
    return array


KEEPABLE_FORMATS = {"JPEG": "jpeg", "PNG": "png", "WEBP": "webp"}


def source_bytes(path, array: np.ndarray) -> tuple[str, bytes] | None:
    """(format, bytes) of the file `array` was decoded from, when decoding changed nothing
    (8-bit RGB or grey JPEG, PNG or WebP, exactly the array's size): a world file can keep
    those bytes instead of re-encoding the pixels."""
    try:
        with Image.open(path) as im:
            fmt, mode, size = im.format, im.mode, im.size
        if fmt not in KEEPABLE_FORMATS or mode not in ("RGB", "L") \
                or size != (array.shape[1], array.shape[0]):
            return None
        return KEEPABLE_FORMATS[fmt], Path(path).read_bytes()
    except (OSError, ValueError):
        return None


def _to_bgr8(im: Image.Image) -> np.ndarray:
    if im.mode in ("I;16", "I;16B", "I;16L", "I"):
        a = np.asarray(im, dtype=np.float64)
        peak = 65535.0 if im.mode.startswith("I;16") or a.max() > 255 else 255.0
        gray = np.clip(np.rint(a * (255.0 / peak)), 0, 255).astype(np.uint8)
        return np.ascontiguousarray(np.repeat(gray[:, :, None], 3, axis=2))
    if im.mode == "F":
        gray = np.clip(np.rint(np.asarray(im) * 255.0), 0, 255).astype(np.uint8)
        return np.ascontiguousarray(np.repeat(gray[:, :, None], 3, axis=2))
    rgb = np.asarray(im.convert("RGB"))
    return np.ascontiguousarray(rgb[:, :, ::-1])


def load_tile(path: str | os.PathLike, max_pixels: int = PIXEL_LIMIT) -> np.ndarray:
    """Read any image file (no aspect rule) as 8-bit BGR, with the same size checks."""
    width, height, fmt = probe(path)
    if width * height > max_pixels:
        raise ImageLoadError(f"{path}: the image is {width}×{height}, above the limit")
    check_data(path, fmt, width, height)
    return _decode(path)


def check_data(path, fmt: str, width: int, height: int) -> None:
    """Refuse a file too short for the size its header declares, before decoding it."""
    try:
        problem = missing_data(path, fmt, width, height)
    except OSError as exc:
        raise ImageLoadError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if problem:
        raise ImageLoadError(f"{path}: {problem}")


def _decode(path) -> np.ndarray:
    """Decode a probed file with Pillow (truncation is an error, not half an image)."""
    try:
        with Image.open(path) as im:
            im.load()
            return _to_bgr8(im)
    except (OSError, ValueError, SyntaxError) as exc:
        raise ImageLoadError(f"{path}: the image is damaged or truncated ({exc})") from None


def from_array(array: np.ndarray, what: str = "panorama") -> np.ndarray:
    """Normalise an in-memory image to 8-bit BGR with the same rules as files."""
    if not isinstance(array, np.ndarray) or array.ndim not in (2, 3) or array.size == 0:
        raise ImageLoadError(f"{what}: not an image array")
    if array.ndim == 3 and array.shape[2] not in (1, 3, 4):
        raise ImageLoadError(f"{what}: {array.shape[2]} channels is not an image")
    if array.dtype == np.uint16:
        array = (array.astype(np.uint32) * 255 + 32767) // 65535
    elif array.dtype.kind == "f":
        if not np.isfinite(array).all():
            raise ImageLoadError(f"{what}: the image contains NaN or infinite values")
        array = np.clip(np.rint(array * 255.0), 0, 255)
    elif array.dtype != np.uint8:
        raise ImageLoadError(f"{what}: dtype {array.dtype} is not an image type")
    array = array.astype(np.uint8, copy=False)
    if array.ndim == 2:
        array = array[:, :, None]
    if array.shape[2] == 1:
        array = np.repeat(array, 3, axis=2)
    elif array.shape[2] == 4:
        array = array[:, :, :3]
    if check_size(what, array.shape[1], array.shape[0]):
        h = round((array.shape[1] / 2 + array.shape[0]) / 2)
        array = cv2.resize(array, (2 * h, h), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(array)


def encode_png(image: np.ndarray, level: int = PNG_LEVEL) -> bytes:
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, level])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def encode_jpeg(image: np.ndarray, quality: int = 85) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def blob_problem(data: bytes) -> str | None:
    """Why encoded image bytes cannot be the image their header declares (None if they can),
    decided before a decoder allocates that size."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            fmt, (width, height) = im.format or "?", im.size
    except (OSError, ValueError, SyntaxError) as exc:
        return f"not an image ({exc})"
    return missing_data(data, fmt, width, height)


def decode(data: bytes) -> np.ndarray | None:
    """Decode PNG/JPEG bytes written by the editor; None if they are damaged."""
    if not data:
        return None
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


# Stretch maps are stored as 16-bit PNG of log2: 1/2048 octave steps over ±16 octaves.
def encode_stretch(stretch: np.ndarray) -> bytes:
    level = 32768.0 + 2048.0 * np.log2(np.clip(stretch, 2.0 ** -15, 2.0 ** 15))
    return encode_png(np.clip(np.rint(level), 0, 65535).astype(np.uint16))


def decode_stretch(data: bytes) -> np.ndarray | None:
    level = decode(data)
    if level is None or level.dtype != np.uint16 or level.ndim != 2:
        return None
    return np.exp2((level.astype(np.float32) - 32768.0) / 2048.0)


def thumbnail(panorama: np.ndarray, width: int = THUMBNAIL_WIDTH) -> np.ndarray:
    h = max(1, width // 2)
    return cv2.resize(panorama, (width, h), interpolation=cv2.INTER_AREA)


WRITABLE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".tif", ".tiff", ".bmp")


def check_writable_suffix(path) -> None:
    suffix = Path(path).suffix.lower()
    if suffix and suffix not in WRITABLE_SUFFIXES:
        raise OutputError(path, f"cannot write {suffix} images (use one of "
                          f"{', '.join(WRITABLE_SUFFIXES)})")


def fit_width(image: np.ndarray, max_width: int | None) -> np.ndarray:
    """A 2:1 panorama (or map) scaled down to at most `max_width`; narrower ones as they are."""
    if max_width and image.shape[1] > max_width:
        w = max(2, max_width // 2 * 2)
        return cv2.resize(image, (w, w // 2), interpolation=cv2.INTER_AREA)
    return image


def save_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an image file atomically (temp file + rename) in the format of its suffix."""
    path = Path(path)
    check_writable_suffix(path)
    suffix = path.suffix.lower() or ".png"
    check_output(path)  # before the encoding's work
    ok, buf = cv2.imencode(suffix, image)
    if not ok:
        raise OutputError(path, f"cannot encode an image as {suffix}")
    write_bytes(path, buf.tobytes())
