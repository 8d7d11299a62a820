"""A scene's depth for the web tour: its surface grid as one lossless 8-bit RGB PNG (pure
numpy/OpenCV).

The viewer builds the scene's mesh from it (resources/web/unroll-geometry.js). Browsers
decode every image to 8 bits a channel, so a 16-bit code is split over two channels:
red the high byte and green the low byte of log2 distance, coded as the world file codes
it (`editor.world.depth`: 2^-10 … 2^17, 65535 = the sky). Blue tells which quads make the
surface, so the browser cuts the mesh exactly where the editor does
(`mesh.surface_quads`, the depth warp's test): the quad whose top-left node this pixel is
is kept (255), filled at its nearer corners' distance (128), or left open (0), plus 8 × the
triangle of a cut quad that is kept (`mesh.kept_halves`, 1–4: a c b, b c d, a c d, a d b),
so the browser's silhouettes run along the depth edge too (a viewer that does not know the
halves reads 128 + 8k as filled and 8k as open, as before).

The grid is the depth map point-sampled on rows × 2·rows of its own pixels
(`mesh.Grid.sample`), so every node is a distance the scene really has, never a blend
across a silhouette; the viewer gives node (i, j) the direction of the grid's own pixel
centre, which is within half a full-size pixel of the sampled one's.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..world.depth import INFINITY_CODE, LOG_MAX, LOG_MIN
from ..geometry.mesh import Grid, kept_halves, surface_quads

MIN_WIDTH, MAX_WIDTH = 256, 1024   # the grid's width (nodes round the horizon)
FRACTION = 4                       # …else a quarter of the panorama's
KEPT, FILLED, HALF = 255, 128, 8


def encoding() -> dict:
    """The coding above, for the bundle's world data: the viewer reads it from there."""
    return {"log_min": LOG_MIN, "log_max": LOG_MAX, "infinity": INFINITY_CODE,
            "kept": KEPT, "filled": FILLED, "half": HALF}


def grid_width(pano_width: int, depth_width: int) -> int:
    """Nodes round the horizon for a panorama `pano_width` wide: a quarter of its width
    within MIN_WIDTH … MAX_WIDTH, never finer than the panorama or the depth map."""
    width = min(MAX_WIDTH, max(MIN_WIDTH, pano_width // FRACTION), pano_width, depth_width)
    return max(2, width - width % 2)


def encode(depth: np.ndarray, width: int) -> bytes:
    """The PNG of `depth` (H×2H ray distances, inf = sky) on a grid `width` nodes wide."""
    grid = Grid.sample(np.asarray(depth, np.float32), width // 2).depth
    finite = np.isfinite(grid)
    scale = (INFINITY_CODE - 1) / (LOG_MAX - LOG_MIN)
    level = (np.log2(np.clip(np.where(finite, grid, 1.0), 2.0 ** LOG_MIN, 2.0 ** LOG_MAX))
             - LOG_MIN) * scale
    code = np.where(finite, np.rint(level), INFINITY_CODE).astype(np.uint16)
    keep, fill = surface_quads(grid)
    quads = np.zeros(grid.shape, np.uint8)
    quads[:-1][fill] = FILLED
    quads[:-1] += HALF * np.where(keep, 0, kept_halves(grid)).astype(np.uint8)
    quads[:-1][keep] = KEPT
    bgr = np.stack([quads, (code & 0xFF).astype(np.uint8), (code >> 8).astype(np.uint8)], -1)
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise ValueError("depth encoding failed")
    return buf.tobytes()


def decode(data: bytes) -> np.ndarray | None:
    """The grid's depths (rows × 2·rows float32, inf = sky) from `encode`'s PNG, or None."""
    # The header first: a grid is never wider than MAX_WIDTH, so a hostile bundle's huge
    # (well-compressed) PNG is refused before OpenCV allocates it.
    if data[:8] != b"\x89PNG\r\n\x1a\n" or len(data) < 24:
        return None
    width, height = (int.from_bytes(data[k:k + 4], "big") for k in (16, 20))
    if width > MAX_WIDTH or height > MAX_WIDTH:
        return None
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.shape[1] != 2 * bgr.shape[0]:
        return None
    code = (bgr[..., 2].astype(np.uint16) << 8) | bgr[..., 1].astype(np.uint16)
    scale = (LOG_MAX - LOG_MIN) / (INFINITY_CODE - 1)
    depth = np.exp2(code.astype(np.float32) * np.float32(scale) + np.float32(LOG_MIN))
    depth[code == INFINITY_CODE] = np.inf
    return depth
