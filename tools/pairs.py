"""Restoration pairs with ground truth, and the metrics to judge them (pure numpy/OpenCV).

A textured unit sphere is the one world where the warp is exact, so it isolates
what restoration is for: detail the move magnified away. The old viewpoint
sees the texture at the working size; the truth at the new viewpoint is the
warp of the full-resolution texture, area-averaged down to the working size
(supersampled); the input is the warp of the working-size view. Real
panoramas and demo-world renders serve as textures.

The demo world also gives depth-warp pairs with holes (`depth_pair`): the render at
the old viewpoint, depth-warped with its exact depth and healed as `spawn_scene` heals
it (`reprojection.heal_holes`: holes inpainted with TELEA, stretch 1/16 in them), against
the render at the new viewpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from editor.geometry import synth
from editor import warp
from editor.geometry.reprojection import heal_holes, reproject_panorama


@dataclass(frozen=True)
class Pair:
    distorted: np.ndarray   # the warp of what the old viewpoint saw (input)
    stretch: np.ndarray     # its stretch map
    truth: np.ndarray       # the true view from the new viewpoint
    holes: np.ndarray | None = None   # pixels no source surface reached (depth pairs)


def downscale(image: np.ndarray, width: int) -> np.ndarray:
    if image.shape[1] == width:
        return image
    return cv2.resize(image, (width, width // 2), interpolation=cv2.INTER_AREA)


def sphere_pair(texture: np.ndarray, yaw: float, step: float, width: int) -> Pair:
    """A pair on the sphere world textured with `texture` (wider than `width`)."""
    if texture.shape[1] < 2 * width:
        raise ValueError("the texture must be at least twice the working width")
    seen = downscale(texture, width)
    distorted = warp.warp_panorama(seen, yaw, step)
    truth = downscale(warp.warp_panorama(texture, yaw, step), width)
    return Pair(distorted, warp.stretch_map(seen.shape, yaw, step), truth)


def depth_pair(seed: int, yaw: float, step: float, width: int) -> Pair:
    """A depth-warp pair in the demo world `seed`: from the origin, `step` towards `yaw`."""
    src = synth.render_demo(0, 0, width, seed=seed, supersample=2)
    a = math.radians(yaw)
    truth = synth.render_demo(step * math.cos(a), step * math.sin(a), width, seed=seed,
                              supersample=2).image
    healed = heal_holes(reproject_panorama(src.image, yaw, step, "depth", depth=src.depth))
    return Pair(healed.image, healed.stretch, truth, healed.holes)


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    err = (a.astype(np.float64) - b.astype(np.float64)) ** 2
    if mask is not None:
        err = err[mask]
    mse = err.mean()
    return float("inf") if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean SSIM (Wang et al. 2004, Gaussian window σ 1.5) over `mask`, on luminance."""
    def gray(x):
        x = x.astype(np.float32)
        return x if x.ndim == 2 else cv2.cvtColor(x, cv2.COLOR_BGR2GRAY)
    x, y = gray(a), gray(b)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(z):
        return cv2.GaussianBlur(z, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)
    mx, my = blur(x), blur(y)
    sxx, syy, sxy = blur(x * x) - mx * mx, blur(y * y) - my * my, blur(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(s[mask].mean() if mask is not None else s.mean())
