"""Parallax-correct walking between two linked scenes (pure numpy, no Qt).

A frame at time t of a walk from scene A to scene B, displaced by D: the view
rays leave the point t·D (in A's frame) and meet A's proxy (sphere or floor,
the warp's geometry), where A's panorama is looked up; the same rays leave
(t − 1)·D in B's frame and meet B's proxy, which gives B seen from behind its
centre. The two are cross-faded, so the camera translates through A's
reprojected world into B's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .equirect import PAD, pad_for_sampling
from .warp import Proxy, trace

MAX_OFFSET = 0.9  # the proxies are unit spheres: the eye must stay inside them


@dataclass(frozen=True)
class WalkPlan:
    """What a walk needs, computed once: the padded panoramas and the view rays."""

    source: np.ndarray          # padded A
    target: np.ndarray          # padded B
    source_shape: tuple
    target_shape: tuple
    rays: tuple                 # (dx, dy, dz) float32 arrays of the view
    displacement: tuple         # (x, y) from A to B, clamped inside the sphere
    source_proxy: Proxy
    target_proxy: Proxy


def plan_walk(pano_a: np.ndarray, pano_b: np.ndarray, rays: np.ndarray, yaw_deg: float,
              distance: float, proxy_a: Proxy = Proxy(), proxy_b: Proxy = Proxy()) -> WalkPlan:
    d = min(float(distance), MAX_OFFSET)
    a = math.radians(yaw_deg)
    dx, dy, dz = (np.ascontiguousarray(rays[..., i], dtype=np.float32) for i in range(3))
    return WalkPlan(pad_for_sampling(pano_a), pad_for_sampling(pano_b), pano_a.shape,
                    pano_b.shape, (dx, dy, dz), (d * math.cos(a), d * math.sin(a)),
                    proxy_a, proxy_b)


def _look_up(padded, shape, rays, cx, cy, proxy):
    px, py, pz, _ = trace(*rays, np.float32(cx), np.float32(cy), proxy)
    h, w = shape[:2]
    u = np.arctan2(py, px) * np.float32(w / (2 * math.pi)) + np.float32(w / 2 - 0.5 + PAD)
    v = np.float32(h / 2 - 0.5 + PAD) - np.arctan2(pz, np.hypot(px, py)) * np.float32(h / math.pi)
    return cv2.remap(padded, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def smoothstep(t: float) -> float:
    t = min(max(t, 0.0), 1.0)
    return t * t * (3 - 2 * t)


def walk_frame(plan: WalkPlan, t: float, fade: tuple[float, float] = (0.25, 0.85)) -> np.ndarray:
    """The view at time t ∈ [0, 1] (0: standing in A, 1: standing in B)."""
    s = smoothstep(t)
    ox, oy = plan.displacement
    alpha = smoothstep((t - fade[0]) / (fade[1] - fade[0]))
    if alpha <= 0.0:
        return _look_up(plan.source, plan.source_shape, plan.rays, s * ox, s * oy,
                        plan.source_proxy)
    if alpha >= 1.0:
        return _look_up(plan.target, plan.target_shape, plan.rays, (s - 1) * ox, (s - 1) * oy,
                        plan.target_proxy)
    a = _look_up(plan.source, plan.source_shape, plan.rays, s * ox, s * oy, plan.source_proxy)
    b = _look_up(plan.target, plan.target_shape, plan.rays, (s - 1) * ox, (s - 1) * oy,
                 plan.target_proxy)
    return cv2.addWeighted(a, 1.0 - alpha, b, alpha, 0.0)
