"""Equirectangular conventions and seam-aware sampling.

Column x of a W-wide panorama has yaw (x + 0.5)/W·360° − 180° (yaw 0 at the
centre, east to the right); row y of an H-high one has pitch
90° − (y + 0.5)/H·180°. Directions are unit vectors in the world frame:
x = yaw 0 ("north"), y = yaw 90° ("east"), z = up.

Sampling pads the source so that bilinear lookups across the left/right edge
wrap around and lookups past a pole continue on the opposite meridian, which
is what the sphere actually does there.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..base.errors import BadInput

SUPPORTED_DTYPES = (np.uint8, np.uint16, np.float32)
PAD = 2  # pixels of wrap/pole padding; bilinear needs 1, 2 leaves margin


class PanoramaFormatError(BadInput, ValueError):
    """An array cannot be used as an equirectangular panorama."""


def check_panorama(image: np.ndarray, what: str = "panorama") -> None:
    """Raise PanoramaFormatError unless `image` is a 2:1 H×W[×1|3|4] array."""
    if not isinstance(image, np.ndarray):
        raise PanoramaFormatError(f"{what}: expected a numpy array, got {type(image).__name__}")
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise PanoramaFormatError(
            f"{what}: expected H×W, H×W×1, H×W×3 or H×W×4, got shape {image.shape}")
    if image.dtype.type not in SUPPORTED_DTYPES:
        raise PanoramaFormatError(
            f"{what}: dtype {image.dtype} is not supported (use uint8, uint16 or float32)")
    h, w = image.shape[:2]
    if h < 2 or w != 2 * h:
        raise PanoramaFormatError(
            f"{what}: an equirectangular panorama is twice as wide as high, got {w}×{h}")


def column_yaws(width: int, shift: float = 0.0) -> np.ndarray:
    """Yaw in degrees of each column centre, minus `shift` pixels."""
    return (np.arange(width, dtype=np.float64) + 0.5 - shift) * (360.0 / width) - 180.0


def row_pitches(height: int) -> np.ndarray:
    """Pitch in degrees of each row centre."""
    return 90.0 - (np.arange(height, dtype=np.float64) + 0.5) * (180.0 / height)


def directions(yaw_deg, pitch_deg) -> np.ndarray:
    """Unit vectors (…, 3) for yaw/pitch in degrees (broadcast)."""
    yaw = np.radians(yaw_deg)
    pitch = np.radians(pitch_deg)
    cp = np.cos(pitch)
    return np.stack(np.broadcast_arrays(cp * np.cos(yaw), cp * np.sin(yaw), np.sin(pitch)), -1)


def angles(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(yaw, pitch) in degrees of vectors (…, 3); they need not be unit length."""
    x, y, z = vectors[..., 0], vectors[..., 1], vectors[..., 2]
    return np.degrees(np.arctan2(y, x)), np.degrees(np.arctan2(z, np.hypot(x, y)))


def pixel_coords(yaw_deg, pitch_deg, width: int, height: int):
    """Source pixel coordinates (pixel centres at integers) of yaw/pitch."""
    u = np.mod((np.asarray(yaw_deg) + 180.0) * (width / 360.0) - 0.5, width)
    v = (90.0 - np.asarray(pitch_deg)) * (height / 180.0) - 0.5
    return u, v


def pad_for_sampling(image: np.ndarray, pad: int = PAD) -> np.ndarray:
    """Pad with the wrapped longitude left/right and across-the-pole rows top/bottom."""
    return cv2.copyMakeBorder(_pad_poles(image, pad), 0, 0, pad, pad, cv2.BORDER_WRAP)


def _pad_poles(image: np.ndarray, pad: int = PAD) -> np.ndarray:
    """Rows past each pole: the rows before it, on the opposite meridian (half a turn)."""
    h, w = image.shape[:2]
    top = np.roll(image[pad - 1::-1], w // 2, axis=1)
    bottom = np.roll(image[: h - pad - 1: -1], w // 2, axis=1)
    return np.concatenate([top, image, bottom], axis=0)


@dataclass(frozen=True, eq=False)
class SamplingMap:
    """Fixed-point remap tables into a padded source of `source_shape`."""

    map1: np.ndarray
    map2: np.ndarray
    source_shape: tuple[int, int]

    @classmethod
    def from_coords(cls, u: np.ndarray, v: np.ndarray, source_shape) -> "SamplingMap":
        """Build from float pixel coordinates into the unpadded source."""
        mx = (np.asarray(u, np.float32) + PAD)
        my = (np.asarray(v, np.float32) + PAD)
        map1, map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        return cls(map1, map2, tuple(source_shape[:2]))

    @property
    def nbytes(self) -> int:
        return self.map1.nbytes + self.map2.nbytes


def sample(image: np.ndarray, smap: SamplingMap,
           interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Sample `image` through `smap`; keeps dtype and channel count."""
    if image.shape[:2] != smap.source_shape:
        raise PanoramaFormatError(
            f"sampling map is for {smap.source_shape[1]}×{smap.source_shape[0]}, "
            f"image is {image.shape[1]}×{image.shape[0]}")
    out = cv2.remap(pad_for_sampling(image), smap.map1, smap.map2, interpolation,
                    borderMode=cv2.BORDER_REPLICATE)
    if image.ndim == 3 and out.ndim == 2:
        out = out[:, :, None]
    return out


def sample_shifted(image: np.ndarray, smap: SamplingMap, shift: int,
                   interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """`sample` with tables for yaw 0, as if source and output were rolled by `shift` columns.

    out[x] = image[table(x - shift) + shift]: the source is padded to twice its width, so a
    view starting at `shift` is the rolled source, and the two parts of the output are
    remapped straight into place. No table is copied.
    """
    h, w = image.shape[:2]
    shift %= w
    if shift == 0:
        return sample(image, smap, interpolation)
    tall = _pad_poles(image)
    wide = np.concatenate([tall[:, w - PAD:], tall, tall, tall[:, :PAD]], axis=1)
    src = wide[:, shift:shift + w + 2 * PAD]
    out = np.empty_like(image)
    for dst, cols in ((out[:, shift:], slice(0, w - shift)), (out[:, :shift], slice(w - shift, w))):
        part = cv2.remap(src, smap.map1[:, cols], smap.map2[:, cols], interpolation,
                         borderMode=cv2.BORDER_REPLICATE)
        dst[...] = part.reshape(dst.shape)
    return out


def sample_bands(image: np.ndarray, bands, shift: int = 0,
                 interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """`sample` with tables made band by band, so that none is ever held whole: `bands`
    yields (rows, map1, map2), and the columns of each band land `shift` to the right."""
    padded = pad_for_sampling(image)
    out = np.empty_like(image)
    for rows, map1, map2 in bands:
        part = cv2.remap(padded, map1, map2, interpolation, borderMode=cv2.BORDER_REPLICATE)
        out[rows] = np.roll(part.reshape(out[rows].shape), shift, axis=1)
    return out


def sample_float(image: np.ndarray, u: np.ndarray, v: np.ndarray,
                 interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Sample with float coordinate maps (for one-off views that are not cached)."""
    out = cv2.remap(pad_for_sampling(image), (u + PAD).astype(np.float32),
                    (v + PAD).astype(np.float32), interpolation,
                    borderMode=cv2.BORDER_REPLICATE)
    if image.ndim == 3 and out.ndim == 2:
        out = out[:, :, None]
    return out
