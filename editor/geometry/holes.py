"""Depth inside the holes a move reveals, grown in from their far side (pure Python)."""

import cv2
import numpy as np

SKY_KEY = np.float32(1e30)  # infinity, as a number that dilation can carry


def complete_holes(depth: np.ndarray, holes: np.ndarray) -> np.ndarray:
    """Depth inside `holes` from the far side of their boundary: a disocclusion shows what
    lies behind, so each hole grows in from the part of its rim that is farther than the
    midpoint (in log depth) between its nearest and farthest rim pixels."""
    out = np.where(np.isinf(depth), SKY_KEY, depth).astype(np.float32)
    holes = holes.astype(bool)
    if not holes.any():
        return depth.astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    count, labels = cv2.connectedComponents(holes.astype(np.uint8), connectivity=8)
    ring = (cv2.dilate(holes.astype(np.uint8), kernel) > 0) & ~holes
    ring_label = cv2.dilate(labels.astype(np.float32), kernel).astype(np.int64)[ring]
    logd = np.log(np.maximum(out[ring], 1e-12))
    lo = np.full(count, np.inf)
    hi = np.full(count, -np.inf)
    np.minimum.at(lo, ring_label, logd)
    np.maximum.at(hi, ring_label, logd)
    seeds = np.zeros_like(holes)
    seeds[ring] = logd >= (lo[ring_label] + hi[ring_label]) / 2
    grown = np.where(seeds, out, 0.0).astype(np.float32)
    known = seeds.copy()
    missing = holes.copy()
    for _ in range(max(out.shape)):
        if not missing.any():
            break
        nxt = cv2.dilate(grown, kernel)
        take = missing & (cv2.dilate(known.astype(np.uint8), kernel) > 0)
        if not take.any():
            break
        grown[take] = nxt[take]
        known |= take
        missing &= ~take
    result = np.where(holes, grown, out)
    result[missing] = SKY_KEY  # out of reach of any rim: far away
    return np.where(result >= SKY_KEY / 2, np.inf, result).astype(np.float32)
