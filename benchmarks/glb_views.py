"""Pictures of a glb, ray cast with Embree (trimesh + embreex, `pip install -e '.[bench]'`):
an overview from above and views from between scenes, textured, nearest texel, no light.

    python benchmarks/glb_views.py WORLD.glb OUT_PREFIX [--size 640]

writes OUT_PREFIX-above.png and OUT_PREFIX-between-N.png (the bench's viewpoints).
"""

import argparse
import io
import sys
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from bench_world_3d import VIEWPOINTS  # noqa: E402


def look_at(eye, target, size, hfov):
    """Unit ray directions (H×W×3) of a pinhole camera at `eye` looking at `target`."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    w, h = size
    f = (w / 2) / np.tan(np.radians(hfov) / 2)
    xs, ys = np.meshgrid(np.arange(w) - w / 2 + 0.5, np.arange(h) - h / 2 + 0.5)
    d = forward * f + right * xs[..., None] - up * ys[..., None]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def render(scene, eye, target, size=(640, 400), hfov=90.0):
    import trimesh
    parts, textures = [], []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        g = scene.geometry[name].copy()
        g.apply_transform(transform)
        parts.append(g)
        textures.append(np.asarray(g.visual.material.baseColorTexture.convert("RGB")))
    merged = trimesh.util.concatenate(parts)
    owner = np.concatenate([np.full(len(p.faces), k) for k, p in enumerate(parts)])
    uv = np.concatenate([p.visual.uv for p in parts])
    rays = look_at(np.asarray(eye, float), np.asarray(target, float), size, hfov).reshape(-1, 3)
    where, ray, tri = merged.ray.intersects_location(np.broadcast_to(eye, rays.shape), rays,
                                                     multiple_hits=False)
    image = np.full((len(rays), 3), (235, 225, 215), np.uint8)  # the sky: left out
    corners = merged.triangles[tri]
    bary = trimesh.triangles.points_to_barycentric(corners, where)
    tex_uv = np.einsum("ij,ijk->ik", bary, uv[merged.faces[tri]])
    for k, texture in enumerate(textures):
        mine = owner[tri] == k
        th, tw = texture.shape[:2]
        u = np.clip((tex_uv[mine, 0] % 1.0) * tw, 0, tw - 1).astype(int)
        v = np.clip((1.0 - tex_uv[mine, 1]) * th, 0, th - 1).astype(int)
        image[ray[mine]] = texture[v, u]
    return cv2.cvtColor(image.reshape(size[1], size[0], 3), cv2.COLOR_RGB2BGR)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("glb")
    ap.add_argument("prefix")
    ap.add_argument("--size", type=int, default=640)
    args = ap.parse_args()
    import trimesh
    scene = trimesh.load(io.BytesIO(Path(args.glb).read_bytes()), file_type="glb",
                         force="scene")
    height = float(scene.metadata.get("camera_height", 0.3)) if scene.metadata else 0.3
    size = (args.size, args.size * 5 // 8)
    # From above and behind the south-west corner, looking at the middle of the world.
    cv2.imwrite(f"{args.prefix}-above.png",
                render(scene, np.array([-2.2, 3.2, 2.2]), np.array([0.3, 0.0, -0.3]), size, 70))
    for n, (x, y) in enumerate(VIEWPOINTS):
        eye = np.array([y, height, -x])
        cv2.imwrite(f"{args.prefix}-between-{n}.png",
                    render(scene, eye, eye + np.array([0.3, -0.12, -1.0]), size, 90))


if __name__ == "__main__":
    main()
