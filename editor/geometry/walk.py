"""Parallax-correct walking between two linked scenes (pure numpy, no Qt).

A frame at time t of a walk from scene A to scene B, displaced by D: the view
rays leave the point t·D (in A's frame) and meet A's surface, where A's panorama
is looked up; the same rays leave (t − 1)·D in B's frame and meet B's surface,
which gives B seen from behind its centre. The two are cross-faded, so the
camera translates through A's reprojected world into B's.

A scene's surface is its depth when it has one, else its proxy (sphere or floor,
the warp's geometry). Through a depth map the hit is found backwards, as relief
mapping does: the ray meets a sphere of the depth seen in the last guessed
direction, and a few rounds of that converge wherever the surface is smooth. It
is ~10× cheaper per frame than forward-warping the mesh, and what it gets wrong
— the rubber sheet over a disocclusion — is what the cross-fade covers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

import cv2
import numpy as np

from .equirect import PAD, pad_for_sampling
from .reprojection import proxy_hits
from ..warp import Proxy

MAX_OFFSET = 0.9  # the proxies are unit spheres: the eye must stay inside them
# Fixed-point rounds through a depth map. Undamped, the guess overshoots at silhouettes
# and odd counts end on the better side (measured on the demo world: 3 beats 2, 4 and 8).
DEPTH_ROUNDS = 3
FAR = 1e4         # the distance the sky is put at (its direction is what matters)
DEPTH_WIDTH = 1024  # the depth is looked up at this width at most


@dataclass(frozen=True)
class DepthSurface:
    """A scene's depth prepared for lookups: padded for wrap-around, sky at FAR."""

    padded: np.ndarray      # (H + 2·PAD) × (W + 2·PAD) float32
    shape: tuple

    @classmethod
    def of(cls, depth: np.ndarray) -> "DepthSurface":
        depth = np.asarray(depth, np.float32)
        if depth.shape[1] > DEPTH_WIDTH:  # nearest: no depth between two surfaces
            depth = cv2.resize(depth, (DEPTH_WIDTH, DEPTH_WIDTH // 2),
                               interpolation=cv2.INTER_NEAREST)
        depth = np.minimum(np.nan_to_num(depth, nan=FAR, posinf=FAR), FAR)
        return cls(pad_for_sampling(depth), depth.shape)


Surface = Union[Proxy, DepthSurface]


def surface_of(world, scene_id: str) -> Surface:
    """What a walk moves through: the scene's depth when it has one (the parallax of
    what is really there), else the world's floor proxy."""
    depth = world.scene(scene_id).depth
    if depth is not None:
        return DepthSurface.of(depth.get())
    return Proxy.make("floor", world.camera_height)


@dataclass(frozen=True)
class WalkPlan:
    """What a walk needs, computed once: the padded panoramas and the view rays."""

    source: np.ndarray          # padded A
    target: np.ndarray          # padded B
    source_shape: tuple
    target_shape: tuple
    rays: tuple                 # (dx, dy, dz) float32 arrays of the view
    displacement: tuple         # (x, y) from A to B, clamped inside the sphere
    source_proxy: Surface
    target_proxy: Surface


def plan_walk(pano_a: np.ndarray, pano_b: np.ndarray, rays: np.ndarray, yaw_deg: float,
              distance: float, proxy_a: Surface = Proxy(),
              proxy_b: Surface = Proxy()) -> WalkPlan:
    """`proxy_a`/`proxy_b`: each scene's surface, a Proxy or a DepthSurface. Through depth
    the eye may go as far as the link's length (a proxy is a unit sphere it must stay in)."""
    depths = isinstance(proxy_a, DepthSurface) and isinstance(proxy_b, DepthSurface)
    d = float(distance) if depths else min(float(distance), MAX_OFFSET)
    a = math.radians(yaw_deg)
    dx, dy, dz = (np.ascontiguousarray(rays[..., i], dtype=np.float32) for i in range(3))
    return WalkPlan(pad_for_sampling(pano_a), pad_for_sampling(pano_b), pano_a.shape,
                    pano_b.shape, (dx, dy, dz), (d * math.cos(a), d * math.sin(a)),
                    proxy_a, proxy_b)


def _pixel(px, py, pz, shape):
    """Padded pixel coordinates of the directions (px, py, pz)."""
    h, w = shape[:2]
    u = np.arctan2(py, px) * np.float32(w / (2 * math.pi)) + np.float32(w / 2 - 0.5 + PAD)
    v = np.float32(h / 2 - 0.5 + PAD) - np.arctan2(pz, np.hypot(px, py)) * np.float32(h / math.pi)
    return u, v


def trace_depth(dx, dy, dz, cx, cy, surface: DepthSurface):
    """Where rays from (cx, cy, 0) in directions d meet the depth surface (its scene's
    frame): each round intersects the sphere whose radius is the depth seen in the last
    round's direction, starting from the direction d itself."""
    cx, cy = np.float32(cx), np.float32(cy)
    b = cx * dx + cy * dy
    c2 = np.float32(cx * cx + cy * cy)
    px, py, pz = dx, dy, dz
    for _ in range(DEPTH_ROUNDS):
        u, v = _pixel(px, py, pz, surface.shape)
        r = cv2.remap(surface.padded, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        # An eye beyond the surface seen (r < |c|) keeps to the sphere through the eye.
        t = np.sqrt(np.maximum(b * b - c2 + r * r, 0.0)) - b
        t = np.maximum(t, np.float32(1e-3))
        px, py, pz = cx + t * dx, cy + t * dy, t * dz
    return px, py, pz


def _look_up(padded, shape, rays, cx, cy, surface: Surface):
    dx, dy, dz = rays
    if isinstance(surface, DepthSurface):
        px, py, pz = trace_depth(dx, dy, dz, cx, cy, surface)
    else:
        px, py, pz = proxy_hits(dx, dy, dz, np.float32(cx), np.float32(cy), surface)
    u, v = _pixel(px, py, pz, shape)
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


def free_view(panorama: np.ndarray, surface: Surface, offset: tuple[float, float],
              yaw_deg: float, pitch_deg: float, hfov_deg: float, width: int,
              height: int) -> np.ndarray:
    """A width×height pinhole view from `offset` (x, y from the scene's viewpoint, at eye
    height) through the scene's surface: what a walk shows from there, standing still."""
    from .perspective import view_directions
    rays = view_directions(yaw_deg, pitch_deg, hfov_deg, width, height)
    dx, dy, dz = (np.ascontiguousarray(rays[..., i], dtype=np.float32) for i in range(3))
    return _look_up(pad_for_sampling(panorama), panorama.shape, (dx, dy, dz), offset[0],
                    offset[1], surface)
