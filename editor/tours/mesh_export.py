"""3-D exports of a world, written with trimesh: `glb`, one binary glTF 2.0 with a textured
mesh per scene, and `ply`, the scenes' surfaces as coloured points (pure Python, no Qt).

Each scene with depth is one node, named "ID: title", at its viewpoint in world
coordinates (glTF axes, floor at Y = 0; `editor/mesh.py`), with the scene's id, title,
position and depth origin in the node's `extras`. Scenes without depth are left out, or
with `proxies` stand as the floor proxy they are warped through (the unit sphere cut by
the floor). Each place is drawn once, by the scene that sees it best; stretched
triangles and fins are cut and the far field stands on a backdrop (`geometry/one_surface.py`);
the points are the kept surfaces' nodes. The sky is left out. The budget (`max_triangles`, `max_points`) is the whole
world's, shared equally by its scenes. The texture is the scene's panorama as a JPEG (at
most `texture_width` wide: GPUs of phones take 4096); materials are unlit
(KHR_materials_unlit, optional: the panorama already holds its light), double-sided.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import cv2
import numpy as np

from .. import __version__
from ..world import images
from ..geometry import mesh, one_surface
from ..world.model import Scene, World, named
from ..restoration.restore import check_cancel
from .bundle import ExportError, scene_order

DEFAULT_MAX_TRIANGLES = 500_000
DEFAULT_MAX_POINTS = 2_000_000
TEXTURE_WIDTH = 4096
GENERATOR = f"Unroll {__version__}"


@dataclass(frozen=True)
class MeshOptions:
    max_triangles: int = DEFAULT_MAX_TRIANGLES   # the whole world's (glb)
    max_points: int = DEFAULT_MAX_POINTS         # the whole world's (ply)
    proxies: bool = False                        # scenes without depth as their proxy
    texture_width: int = TEXTURE_WIDTH           # glb


class NoDepthToExport(ExportError):
    """A surface export of a world whose scenes have no depth, with no proxies asked for."""


def scenes_without_depth(world: World) -> list[str]:
    return [sid for sid, s in world.scenes.items() if s.depth is None]


def _surfaces(world: World, proxies: bool, budget: int, least: int, rows_for,
              unit: str):
    """How many scenes have a surface to export, and (scene, depth map, origin, budget
    share) for each in export order, one at a time: what was loaded for it is released
    afterwards unless it was loaded before."""
    order = [sid for sid in scene_order(world) if proxies or world.scenes[sid].depth is not None]
    if not order:
        raise NoDepthToExport("no scene has depth to build a surface from (add depth to a "
                          "scene, or export the scenes' floor proxies instead)")
    share = budget // len(order)
    if share < least:
        raise ExportError(f"{budget} {unit} are too few for {len(order)} scene(s): each "
                          f"needs at least {least}")

    def each():
        for sid in order:
            scene = world.scenes[sid]
            if scene.panorama is None:
                raise ExportError(f"{named(scene)} has no panorama")
            refs = [r for r in (scene.depth, scene.panorama) if r is not None and not r.loaded]
            if scene.depth is not None:
                depth, origin = scene.depth.get(), scene.depth_origin or "exact"
            else:
                rows = rows_for(scene.panorama.shape[0], share)
                depth, origin = mesh.proxy_depth(rows, world.camera_height), "proxy"
            yield scene, depth, origin, share
            for ref in refs:
                ref.release()
    return len(order), each()


def _extras(scene: Scene, origin: str, camera_height: float) -> dict:
    return {"unroll_scene": scene.id, "title": scene.title,
            "position": [scene.position[0], scene.position[1]], "depth": origin,
            "camera_height": camera_height}


def _witnesses(world: World, surfaces, rows_for_share) -> list[one_surface.Viewer]:
    """Each exported scene as a witness of the places the others show: its viewpoint and
    its depth on its mesh's own grid (what its mesh draws is what it may take)."""
    viewers = []
    for scene, depth, _, share in surfaces:
        rows = rows_for_share(depth.shape[0], share)
        viewers.append(one_surface.Viewer.of(mesh.viewpoint(scene.position, world.camera_height),
                                             mesh.Grid.sample(depth, rows)))
    return viewers


def scene_meshes(world: World, options: MeshOptions = MeshOptions(), progress=None,
                 cancel=None, points: bool = False):
    """(scene, depth origin, mesh relative to its viewpoint) for each scene with a
    surface, each place drawn by one scene only (`geometry/one_surface.py`): two passes
    over the scenes, the first for their depth as witnesses, the second for the meshes.
    The grids are the triangle budget's, or with `points` the point budget's."""
    budget = (options.max_points, mesh.MIN_POINTS, mesh.rows_for_points, "points") if points \
        else (options.max_triangles, mesh.MIN_TRIANGLES, mesh.rows_for_triangles, "triangles")
    rows_for = budget[2]
    count, surfaces = _surfaces(world, options.proxies, *budget)
    viewers = _witnesses(world, surfaces, rows_for)
    backdrop = one_surface.Backdrop.round(np.array([v.at for v in viewers]))
    _, surfaces = _surfaces(world, options.proxies, *budget)
    for n, (scene, depth, origin, share) in enumerate(surfaces):
        check_cancel(cancel)
        rows = rows_for(depth.shape[0], share)
        surface = mesh.scene_mesh(depth, 4 * rows * (rows - 1))   # that grid's triangles
        here = viewers[n].at
        placed = surface.vertices.astype(np.float64) + here
        keep = one_surface.kept_faces(placed[surface.faces], n, viewers, backdrop,
                                      one_surface.grid_angle(rows), surface.filled)
        # The far field is the owner's; a triangle of another that reaches past the
        # backdrop from inside ends on it, so the surfaces meet there without a gap.
        yield scene, origin, surface.subset(keep, backdrop.pulled_in(placed, here) - here)
        if progress:
            progress(n + 1, count)


def glb_bytes(world: World, options: MeshOptions = MeshOptions(), progress=None,
              cancel=None) -> bytes:
    """The world as one binary glTF: a textured mesh per scene with depth."""
    import trimesh
    from PIL import Image

    scene_graph = trimesh.Scene(metadata={
        "unroll_world": world.title, "camera_height": world.camera_height,
        "axes": "+X east, +Y up, +Z south (Unroll's y, z, -x); floor at Y = 0"})
    for scene, origin, surface in scene_meshes(world, options, progress, cancel):
        if len(surface.faces):  # an all-sky scene, or one whose places others show better
            # trimesh counts texture rows from the bottom (OpenGL's way) and flips them
            # back to glTF's top-down when writing.
            uv = surface.uv.copy()
            uv[:, 1] = 1.0 - uv[:, 1]
            texture = Image.open(io.BytesIO(_jpeg(images.fit_width(scene.panorama.get(),
                                                                   options.texture_width))))
            material = trimesh.visual.material.PBRMaterial(
                name=f"{scene.id}-panorama", baseColorTexture=texture, metallicFactor=0.0,
                roughnessFactor=1.0, doubleSided=True)
            geometry = trimesh.Trimesh(surface.vertices, surface.faces, process=False,
                                       visual=trimesh.visual.TextureVisuals(uv, material=material))
            placement = np.eye(4)
            placement[:3, 3] = mesh.viewpoint(scene.position, world.camera_height)
            scene_graph.add_geometry(geometry, node_name=f"{scene.id}: {scene.title}",
                                     geom_name=scene.id, transform=placement,
                                     metadata=_extras(scene, origin, world.camera_height))
    check_cancel(cancel)
    if not scene_graph.geometry:
        raise ExportError("no scene has a surface to export (all sky)")
    return trimesh.exchange.gltf.export_glb(scene_graph, include_normals=False,
                                            tree_postprocessor=_finish_tree)


def _jpeg(panorama: np.ndarray) -> bytes:
    # trimesh writes an image decoded from a JPEG as a JPEG (at Pillow's default quality,
    # 75) and anything else as a PNG, several times larger: so it gets a JPEG, nearly
    # lossless so that its one real encoding is trimesh's.
    ok, buf = cv2.imencode(".jpg", panorama, [cv2.IMWRITE_JPEG_QUALITY, 97])
    if not ok:
        raise ExportError("JPEG encoding failed")
    return buf.tobytes()


def _finish_tree(tree: dict) -> None:
    """Our name as the generator, and every material unlit."""
    tree["asset"]["generator"] = GENERATOR
    for material in tree.get("materials", []):
        material.setdefault("extensions", {})["KHR_materials_unlit"] = {}
    used = set(tree.get("extensionsUsed", [])) | {"KHR_materials_unlit"}
    tree["extensionsUsed"] = sorted(used)


def ply_bytes(world: World, options: MeshOptions = MeshOptions(), progress=None,
              cancel=None) -> bytes:
    """The world's surfaces as coloured points in one binary PLY (glTF axes, as `glb`)."""
    import trimesh

    points, colours = [], []
    for scene, _, surface in scene_meshes(world, options, progress, cancel, points=True):
        # The nodes of its kept surface (not a silhouette's closing patch), once each:
        # the seam's repeated column has u past 1.
        nodes = surface.subset(~surface.filled)
        once = nodes.uv[:, 0] < 1.0
        pano = scene.panorama.get()
        h, w = pano.shape[:2]
        col = np.minimum((nodes.uv[once, 0] * w).astype(np.int64), w - 1)
        row = np.minimum((nodes.uv[once, 1] * h).astype(np.int64), h - 1)
        points.append(nodes.vertices[once] + mesh.viewpoint(
            scene.position, world.camera_height).astype(np.float32))
        colours.append(np.ascontiguousarray(pano[row, col][:, 2::-1]))
    check_cancel(cancel)
    if not sum(map(len, points)):
        raise ExportError("no scene has a surface to export (all sky)")
    cloud = trimesh.PointCloud(np.concatenate(points), colors=np.concatenate(colours))
    return cloud.export(file_type="ply")


WRITERS = {"glb": glb_bytes, "ply": ply_bytes}
MAGIC = {"glb": (b"glTF",), "ply": (b"ply\n", b"ply\r\n")}


def is_model_file(path, fmt: str) -> bool:
    """Whether `path` is a file of format `fmt` (what --force may replace)."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        return False
    return any(head.startswith(m) for m in MAGIC[fmt])
