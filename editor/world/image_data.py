"""Does an image file hold the pixels its header declares? Decided before decoding.

A decoder allocates the declared size first and may then fill what the data lacks: a
175-byte PNG that declares 16384×8192 and holds two rows decodes, without an error, into a
400 MB image that every later step pays for. So before a decode:

- PNG: the IDAT stream is inflated in small pieces and only counted (memory stays a few
  hundred KB): it must give exactly the bytes the header's size, bit depth, colour type and
  interlacing need.
- JPEG: Huffman coding spends at least one bit on every 8×8 luma block (the DC code of a
  progressive first scan; two bits in a baseline scan), so a file smaller than that bound
  cannot be whole. Arithmetic-coded JPEGs have no such bound and are refused (they are rare).
- WebP: libwebp itself refuses truncated data.
- Any other format: at most MAX_PIXELS_PER_BYTE pixels per file byte (a photo compresses
  a hundredfold at most; a far higher ratio is a header that lies).
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from typing import BinaryIO

MAX_PIXELS_PER_BYTE = 1024
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # by colour type
_ADAM7 = [(0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
          (0, 1, 1, 2)]  # (x0, y0, dx, dy) of each interlace pass
_READ = 1 << 16
_ARITHMETIC_SOF = {0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def missing_data(source: str | os.PathLike | bytes, fmt: str, width: int,
                 height: int) -> str | None:
    """Why a file (or its bytes) cannot hold a width×height image (None when it can)."""
    if isinstance(source, bytes):
        return _problem(io.BytesIO(source), len(source), fmt, width, height)
    with open(source, "rb") as f:
        return _problem(f, os.fstat(f.fileno()).st_size, fmt, width, height)


def _problem(f: BinaryIO, size: int, fmt: str, width: int, height: int) -> str | None:
    if fmt == "PNG":
        return _png_problem(f, width, height)
    if fmt in ("JPEG", "MPO"):
        return _jpeg_problem(f, size, width, height)
    if fmt == "WEBP":
        return None
    if width * height > size * MAX_PIXELS_PER_BYTE:
        return _too_small(size, width, height)
    return None


def _too_small(size: int, width: int, height: int) -> str:
    return (f"the image is truncated: {size} bytes cannot hold the {width}×{height} pixels "
            f"its header declares")


def _png_raw_size(width: int, height: int, depth: int, colour: int, interlaced: bool) -> int:
    bits = depth * _PNG_CHANNELS[colour]

    def rows(w: int, h: int) -> int:  # each row: a filter byte and its packed pixels
        return 0 if w == 0 or h == 0 else h * (1 + (w * bits + 7) // 8)
    if not interlaced:
        return rows(width, height)
    return sum(rows((width - x0 + dx - 1) // dx, (height - y0 + dy - 1) // dy)
               for x0, y0, dx, dy in _ADAM7)


def _png_problem(f: BinaryIO, width: int, height: int) -> str | None:
    if f.read(8) != _PNG_SIGNATURE:
        return "not a PNG file"
    inflate = zlib.decompressobj()
    expected = -1  # until the header says
    got = 0
    while True:
        head = f.read(8)
        if len(head) < 8:
            return "the image is truncated (it ends before its IEND chunk)"
        length, kind = struct.unpack(">I4s", head)
        if kind == b"IHDR":
            if length != 13:
                return "the PNG header is damaged"
            w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", f.read(13))
            if (w, h) != (width, height) or colour not in _PNG_CHANNELS:
                return "the PNG header is damaged"
            expected, got = _png_raw_size(w, h, depth, colour, interlace == 1), 0
            f.seek(4, 1)
            continue
        if kind == b"IEND":
            break
        if kind != b"IDAT" or expected < 0:
            f.seek(length + 4, 1)
            continue
        left = length
        while left:
            piece = f.read(min(left, _READ))
            if not piece:
                return "the image is truncated (inside its pixel data)"
            left -= len(piece)
            try:
                # Inflate in bounded pieces, only counting; one byte more shows an excess.
                while piece and got <= expected:
                    got += len(inflate.decompress(piece, min(expected - got + 1, _READ * 16)))
                    piece = inflate.unconsumed_tail
            except zlib.error as exc:
                return f"the pixel data is damaged ({exc})"
            if got > expected:
                return "the pixel data is longer than the header declares"
        f.seek(4, 1)  # the chunk's CRC: Pillow checks it while decoding
    if expected < 0:
        return "the PNG has no header chunk"
    if got < expected:
        return (f"the image is truncated: its pixel data holds {got} of the {expected} bytes "
                f"the {width}×{height} header declares")
    return None


def _jpeg_problem(f: BinaryIO, size: int, width: int, height: int) -> str | None:
    data = f.read(_READ)
    i = 2
    while i + 4 <= len(data):  # walk the markers up to the frame header
        if data[i] != 0xFF:
            break
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        if marker in _ARITHMETIC_SOF:
            return "an arithmetic-coded JPEG, which Unroll does not read"
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            break
        i += 2 + int.from_bytes(data[i + 2:i + 4], "big")
    luma_blocks = -(-width // 8) * -(-height // 8)
    if size * 8 < luma_blocks:
        return _too_small(size, width, height)
    return None
