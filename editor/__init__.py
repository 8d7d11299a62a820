"""Unroll: grow navigable 360° worlds from one panorama.

The core (model, geometry, restoration, document, export) is pure Python and
imports no Qt; the Qt views live in their own modules and import the core.
"""

import os
from importlib.metadata import PackageNotFoundError, version

# OpenCV reads its decoder pixel limit once, when cv2 is first imported: set it
# before any of our modules import cv2, so a hostile image cannot exhaust memory.
PIXEL_LIMIT = 16384 * 8192
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(PIXEL_LIMIT))

# One version, pyproject.toml's, read from the installed distribution's metadata.
try:
    __version__ = version("unroll")
except PackageNotFoundError:  # a checkout on sys.path that was never installed
    __version__ = "0+unknown"
