"""The camera's height over the floor, in sphere radii (pure Python: no OpenCV, so the
model and the CLI's parser can use it cheaply)."""

import math

DEFAULT_CAMERA_HEIGHT = 0.3  # the floor proxy's default, and a new world's
# The eye's height over the floor, in sphere radii. Nearer 0 the floor is seen edge-on and
# its scale (1 / height) overflows; at 1 it touches the sphere's bottom. One range for every
# way in: the CLI, world files, the editor and the geometry.
CAMERA_HEIGHT_RANGE = (0.001, 0.999)


def camera_height_problem(height) -> str | None:
    """Why `height` cannot be a camera height (None when it can)."""
    lo, hi = CAMERA_HEIGHT_RANGE
    try:
        h = float(height)
    except (TypeError, ValueError):
        return f"camera height must be a number, got {height!r}"
    if not (math.isfinite(h) and lo <= h <= hi):
        return f"camera height must be between {lo:g} and {hi:g} sphere radii, got {height}"
    return None
