"""Equirectangular ↔ cube faces in Marzipano's layout (pure numpy/OpenCV).

Marzipano's frame: the view at yaw 0 looks down −z, x is right, y is up; faces
f (−z), b (+z), l (−x), r (+x), u (+y), d (−y). Each face image is seen from
inside, upright for f/b/l/r; the u face's bottom edge meets f's top edge and
the d face's top edge meets f's bottom edge. Our frame (x north, y east, z up)
maps to it as x_m = y, y_m = z, z_m = −x.
"""

from __future__ import annotations

import cv2
import numpy as np

from .equirect import angles, column_yaws, directions, pixel_coords, row_pitches, sample_float

FACES = "bdflru"  # Marzipano's order, also that of its cube-map preview strip


def _face_dirs(face: str, n: int):
    """Marzipano-frame directions (x_m, y_m, z_m) of an n×n face's pixel centres."""
    c = (np.arange(n, dtype=np.float64) + 0.5) * (2.0 / n) - 1.0
    u, v = np.meshgrid(c, c)  # u to the right, v downwards
    one = np.ones_like(u)
    return {"f": (u, -v, -one), "b": (-u, -v, one), "l": (-one, -v, -u), "r": (one, -v, u),
            "u": (u, one, -v), "d": (u, -one, v)}[face]


def face_from_equirect(pano: np.ndarray, face: str, n: int) -> np.ndarray:
    xm, ym, zm = _face_dirs(face, n)
    yaw, pitch = angles(np.stack([-zm, xm, ym], -1))  # back to our frame
    u, v = pixel_coords(yaw, pitch, pano.shape[1], pano.shape[0])
    return sample_float(pano, u, v)


def equirect_from_faces(faces: dict, width: int) -> np.ndarray:
    """An equirectangular panorama (width × width/2) from the six face images."""
    h = width // 2
    n = next(iter(faces.values())).shape[0]
    d = directions(column_yaws(width)[None, :], row_pitches(h)[:, None])
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    xm, ym, zm = y, z, -x
    ax, ay, az = np.abs(xm), np.abs(ym), np.abs(zm)
    out = np.zeros((h, width, 3), np.uint8)
    # For each face: where it is the dominant axis, its (u, v) by inverting _face_dirs.
    choices = {
        "f": ((az >= ax) & (az >= ay) & (zm < 0), lambda: (xm / az, -ym / az)),
        "b": ((az >= ax) & (az >= ay) & (zm > 0), lambda: (-xm / az, -ym / az)),
        "l": ((ax > az) & (ax >= ay) & (xm < 0), lambda: (-zm / ax, -ym / ax)),
        "r": ((ax > az) & (ax >= ay) & (xm > 0), lambda: (zm / ax, -ym / ax)),
        "u": ((ay > ax) & (ay > az) & (ym > 0), lambda: (xm / ay, -zm / ay)),
        "d": ((ay > ax) & (ay > az) & (ym < 0), lambda: (xm / ay, zm / ay)),
    }
    for face, (mask, uv) in choices.items():
        if not mask.any():
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = uv()
        px = ((u + 1.0) * (n / 2.0) - 0.5).astype(np.float32)
        py = ((v + 1.0) * (n / 2.0) - 0.5).astype(np.float32)
        img = faces[face]
        sampled = cv2.remap(img, np.nan_to_num(px), np.nan_to_num(py), cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
        out[mask] = sampled[mask]
    return out
