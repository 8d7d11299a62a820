"""The headless command line: `unroll SUBCOMMAND …` (same as `python -m editor …`)."""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable

from .. import __version__
from ..base.errors import BadInput, UnrollError
from ..world.model import DEFAULT_CAMERA_HEIGHT, MAX_POSITION, grid_step
from ..base.terminal import noise, printable
from . import models as models_cli

SUBCOMMANDS = ("warp", "demo", "new", "spawn", "grow", "add", "reheal", "info", "restore",
               "models", "export", "import", "depth", "scene", "serve")


HEIGHT_RANGE = f"(0..1, default {DEFAULT_CAMERA_HEIGHT:g})"  # of --camera-height

EXIT_BUG = 70  # sysexits' EX_SOFTWARE: not bad input (1) nor a usage mistake (argparse's 2)


class CliError(BadInput):
    """Bad input from the command line, reported as one line and exit status 1."""


# The failures a command reports as one line and exit status 1: Unroll's own (editor.base.errors),
# and the system's (a missing file, a full disk, SQLite's). Anything else is a bug.
REPORTED = (UnrollError, OSError, sqlite3.Error)


def _add_warp_options(p: argparse.ArgumentParser, need_step: bool = True,
                      depth: bool = False, spawning: bool = False) -> None:
    if need_step:
        p.add_argument("--yaw", type=float, required=True, help="direction of the move, degrees")
        p.add_argument("--step", type=float, required=True,
                       help="length of the move, fraction of the sphere radius, in [0, 1)")
    if spawning:
        p.add_argument("--proxy", choices=("auto", "sphere", "floor", "depth"), default="auto",
                       help="scene model: auto (default) is the parent's depth when it has "
                            "one, else the floor; or the unit sphere (the paper's)")
        p.add_argument("--sources", choices=("near", "parent"), default="near",
                       help="near (default): fuse every scene within two steps that saw the "
                            "place (each through its depth, else the proxy); parent: the "
                            "parent alone")
    else:
        p.add_argument("--proxy", choices=("sphere", "floor", "depth") if depth else
                       ("sphere", "floor"), default="sphere",
                       help="scene model: the unit sphere (the paper's), sphere with a floor"
                            + (", or the panorama's own depth (--depth)" if depth else ""))
    p.add_argument("--camera-height", type=float, default=None,
                   help=f"floor proxy: camera height above the floor {HEIGHT_RANGE}")


BACKENDS = ("auto", "classical", "learned", "diffusion", "none")


def _add_restore_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=BACKENDS, default="auto",
                   help="restoration backend (auto picks the best available: diffusion when "
                        "UNROLL_DIFFUSION_MODEL names a model, else learned, else classical)")
    p.add_argument("--model", default=None, metavar="NAME|PATH",
                   help="an installed model's name (`unroll models`), or learned: a .onnx "
                        "file (ours or LaMa's contract); diffusion: an SD ONNX folder")
    p.add_argument("--prompt", default=None, help="prompt (default: the world's)")
    p.add_argument("--negative-prompt", default="", help="diffusion: negative prompt")
    p.add_argument("--strength", type=float, default=0.5, help="restoration strength, 0..1")
    p.add_argument("--steps", type=int, default=20, help="diffusion: denoising steps")
    p.add_argument("--guidance", type=float, default=7.5, help="diffusion: guidance scale")
    p.add_argument("--scheduler", choices=("ddim", "euler", "euler_a"), default="ddim",
                   help="diffusion: sampler (a PNDM config runs with its betas on this)")
    p.add_argument("--seed", type=int, default=0, help="seed of stochastic backends")


def _add_fusion_commands(sub) -> None:
    """`add` and `reheal`: known panoramas at positions, scenes rebuilt from their
    neighbours."""
    p = sub.add_parser("add", help="place a known panorama (a photo, a render) at a world "
                                   "position; prints its id")
    p.add_argument("world")
    p.add_argument("image", help="equirectangular panorama (2:1)")
    p.add_argument("--at", nargs=2, type=float, required=True, metavar=("X", "Y"),
                   help="world position (north, east in sphere radii); on a grid cell's "
                        "place it takes the cell and links with its grid neighbours")
    p.add_argument("--depth", metavar="D.npy|D.exr", default=None,
                   help="its depth (exact, e.g. the render's)")
    p.add_argument("--title", default=None)

    p = sub.add_parser("reheal", help="rebuild a scene from every scene around it (fusion), "
                                      "as a new version")
    p.add_argument("world")
    p.add_argument("id", help="the scene's id")
    p.add_argument("--out", metavar="PANO.png", default=None,
                   help="write the new version here and leave the world as it is")
    p.add_argument("--proxy", choices=("auto", "sphere", "floor", "depth"), default="auto")
    p.add_argument("--camera-height", type=float, default=None)
    p.add_argument("--original", action="store_true",
                   help="re-heal an original panorama (imported, added, the root) too: the "
                        "new version replaces a real image with a synthesis")
    _add_restore_options(p)


def _add_depth_command(sub) -> None:
    p = sub.add_parser("depth", help="estimate depth with a monocular depth model (ONNX; 12 "
                                     "overlapping views merged, metric by the floor): of a "
                                     "panorama, or of a world's scenes (aligned to their "
                                     "neighbours)")
    p.add_argument("src", help="equirectangular panorama (2:1), or W.world")
    p.add_argument("out", nargs="?", default=None,
                   help="with a panorama: OUT.npy (float32 ray distance, inf = sky) or OUT.exr")
    p.add_argument("--model", default=None, metavar="NAME|M.onnx",
                   help="an installed depth model's name (`unroll models`) or a file "
                        "(default: UNROLL_DEPTH_MODEL, else the one installed depth model); "
                        "pixel_values → predicted_depth "
                        "(e.g. Depth Anything V2), image → depth, or MoGe's point map")
    p.add_argument("--camera-height", type=float, default=None,
                   help="the camera's height above the floor, for the metric scale "
                        "(default: the world's, else " f"{DEFAULT_CAMERA_HEIGHT:g})")
    p.add_argument("--all", action="store_true",
                   help="with a world: every scene without depth")
    p.add_argument("--scene", action="append", default=None, metavar="ID",
                   help="with a world: this scene (repeat for more)")
    p.add_argument("--replace", action="store_true",
                   help="with a world: estimate again scenes whose depth was estimated "
                        "before (given depth is never replaced)")
    p.add_argument("--check", action="store_true",
                   help="with a world: measure again how each scene's depth (every scene "
                        "with depth, or --scene ID) agrees with its neighbours'; no model")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="unroll", description="Grow navigable 360° worlds from one panorama. Without a "
        "subcommand, opens the editor (on FILE.world, or on the built-in demo world).")
    parser.add_argument("--version", action="version", version=f"unroll {__version__}")
    parser.add_argument("--smoke-test", metavar="OUT.png", default=None,
                        help="check the install: open the editor offscreen on the demo world, "
                             "spawn a scene, save, reopen, write a screenshot; exit 0 if all "
                             "of that worked")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("warp", help="reproject a panorama to a moved viewpoint",
                       description="Write the panorama seen after moving by STEP towards YAW.")
    p.add_argument("src", help="equirectangular panorama (2:1)")
    p.add_argument("out", help="output image (format from the suffix)")
    _add_warp_options(p, depth=True)
    p.add_argument("--stretch", metavar="MAP.png", default=None,
                   help="also write the stretch map (128 = unchanged, darker = magnified, "
                        "64 grey levels per octave of solid angle)")
    p.add_argument("--depth", metavar="D.npy|D.exr", default=None,
                   help="--proxy depth: the source's depth (ray distance per pixel, in sphere "
                        "radii; inf = sky)")
    p.add_argument("--holes", metavar="HOLES.png", default=None,
                   help="--proxy depth: also write the hole mask (255 = no source surface)")
    p.add_argument("--out-depth", metavar="OUT.npy", default=None,
                   help="--proxy depth: also write the warped depth (from the new viewpoint)")

    p = sub.add_parser("demo", help="render the procedural demo world from a position")
    p.add_argument("out")
    p.add_argument("--x", type=float, default=0.0, help="north coordinate (sphere radii)")
    p.add_argument("--y", type=float, default=0.0, help="east coordinate (sphere radii)")
    p.add_argument("--width", type=int, default=2048)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--supersample", type=int, default=None,
                   help="rays per pixel side (1-4; default 2, as the editor's demo world)")

    p = sub.add_parser("new", help="create a world file")
    p.add_argument("world", help="NAME.world to create")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--image", metavar="PANO", help="start from this panorama")
    src.add_argument("--demo", action="store_true", help="start from the demo world (default)")
    p.add_argument("--title", default=None)
    p.add_argument("--prompt", default=None)
    p.add_argument("--width", type=int, default=2048, help="demo or generated panorama width")
    p.add_argument("--model", default=None, metavar="DIR",
                   help="with --prompt and no --image: generate the first panorama (txt2img)")
    p.add_argument("--steps", type=int, default=25, help="txt2img denoising steps")
    p.add_argument("--seed", type=int, default=0, help="txt2img seed")
    p.add_argument("--guidance", type=float, default=7.5, help="txt2img guidance scale")
    p.add_argument("--negative-prompt", default="", help="txt2img negative prompt")
    p.add_argument("--camera-height", type=float, default=None,
                   help=f"the world's default floor camera height {HEIGHT_RANGE}")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    known = p.add_mutually_exclusive_group()
    known.add_argument("--depth", metavar="D.npy|D.exr", default=None,
                       help="with --image: the panorama's depth (exact, e.g. a render's)")
    known.add_argument("--depth-model", metavar="NAME|M.onnx", default=None,
                       help="with --image: estimate its depth with this model (an installed "
                            "model's name or a file)")

    p = sub.add_parser("spawn", help="warp + restore + add a linked neighbour; prints its id")
    p.add_argument("world")
    p.add_argument("--from", dest="source", required=True, metavar="SCENE")
    _add_warp_options(p, spawning=True)
    _add_restore_options(p)
    p.add_argument("--title", default=None)
    p.add_argument("--replace", action="store_true",
                   help="when the target place already holds a scene, make a new version "
                        "of it (otherwise that is refused)")

    p = sub.add_parser("grow", help="grow the grid breadth-first around a scene (resumable)")
    p.add_argument("world")
    p.add_argument("--from", dest="source", default=None, metavar="SCENE",
                   help="centre scene (default: the start scene)")
    p.add_argument("--rings", type=int, required=True, help="4-neighbour moves from the centre")
    p.add_argument("--step", type=float, help="default: the world's grid spacing, else 0.35")
    _add_warp_options(p, need_step=False, spawning=True)
    _add_restore_options(p)
    p.add_argument("--workers", type=int, default=None, metavar="K",
                   help="spawns at once, each in a worker process (default 1; with --ray, "
                        "the cluster's CPUs); the same world for any K")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the spawns as tasks on the Ray cluster at ADDRESS, or `local`: "
                        "a Ray started here (needs the ray extra: pip install -e '.[ray]')")

    _add_fusion_commands(sub)

    p = sub.add_parser("restore", help="heal a distorted panorama with a restoration backend")
    p.add_argument("src", help="the distorted panorama")
    p.add_argument("out", help="output image")
    p.add_argument("--stretch", metavar="MAP.png", default=None,
                   help="its stretch map as written by `unroll warp --stretch` (without one, "
                        "every pixel counts as magnified 2×)")
    _add_restore_options(p)

    models_cli.add_parser(sub)

    p = sub.add_parser("export", help="write a world bundle: an offline web tour (default), "
                                      "a Pannellum or a Marzipano tour; or the world in 3-D: "
                                      "textured meshes (glb) or coloured points (ply)")
    p.add_argument("world")
    p.add_argument("out", help="output folder (or OUT.zip with --zip), or OUT.glb / OUT.ply")
    p.add_argument("--format", choices=("web", "pannellum", "marzipano", "glb", "ply"),
                   default=None, help="default: glb or ply when OUT ends so, else web")
    p.add_argument("--zip", action="store_true", help="one .zip file instead of a folder")
    p.add_argument("--max-width", type=int, default=None,
                   help="downscale wider panoramas (glb: the textures, default 4096)")
    p.add_argument("--max-triangles", type=int, default=None,
                   help="glb: the whole world's triangle budget, shared by its scenes "
                        "(default 500000)")
    p.add_argument("--max-points", type=int, default=None,
                   help="ply: the whole world's point budget (default 2000000)")
    p.add_argument("--proxies", action="store_true",
                   help="glb, ply: scenes without depth as their floor proxy (the unit sphere "
                        "cut by the floor) instead of leaving them out")
    p.add_argument("--force", action="store_true", help="replace an existing OUT (an earlier "
                                                        "export, never another file)")

    p = sub.add_parser("serve", help="look at a bundle in the browser through a local web "
                                     "server (127.0.0.1 only; Pannellum and Marzipano tours "
                                     "need one)")
    p.add_argument("bundle", help="an exported bundle: a folder or a .zip")
    p.add_argument("--port", type=int, default=None,
                   help="default 8000, or any free port when it is taken; 0: any free port")
    p.add_argument("--no-browser", action="store_true", help="only print the address")

    p = sub.add_parser("import", help="make a world from a tour: a Pannellum config or page, "
                                      "an Unroll web bundle (folder or .zip), a Marzipano "
                                      "data.js, or GPano JPEGs")
    p.add_argument("source", nargs="+")
    p.add_argument("world", help="NAME.world to create")
    p.add_argument("--title", default=None)
    p.add_argument("--force", action="store_true", help="replace an existing world file")

    _add_depth_command(sub)

    p = sub.add_parser("scene", help="write one scene's images: panorama, distorted, stretch "
                                     "map, depth, holes")
    p.add_argument("world")
    p.add_argument("id", help="the scene's id")
    for kind, what in (("panorama", "PANO.png"), ("distorted", "DIST.png"),
                       ("stretch", "MAP.png"), ("depth", "OUT.npy"), ("holes", "HOLES.png")):
        p.add_argument(f"--{kind}", metavar=what, default=None)

    p = sub.add_parser("info", help="scenes, links, grid and lineage of a world")
    p.add_argument("world")
    p.add_argument("--json", action="store_true", help="machine-readable (stable keys)")
    return parser


def run(argv: list[str], smoke_test: Callable[[str], int] | None = None) -> int:
    """Run one command line; `smoke_test` (given by the entry point, which alone may reach
    the Qt layer) runs `--smoke-test OUT.png`."""
    from ..base import interrupts
    interrupts.install()  # Ctrl+C also stops a model run that is inside onnxruntime
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        if args.smoke_test:
            if smoke_test is None:
                raise SystemExit("unroll: --smoke-test runs the editor: start it as `unroll`")
            return smoke_test(args.smoke_test)
        parser.print_help()
        return 0
    try:
        check_arguments(args)
        return COMMANDS[args.command](args)
    except BrokenPipeError:
        # The reader (e.g. `head`) went away: stop quietly, as Unix tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except REPORTED as exc:
        # The documented failures: one line naming what and why, exit status 1.
        print(f"unroll {args.command}: error: {printable(_describe(exc))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"unroll {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 — anything else is a bug: say so, keep details
        log = _bug_report(argv)
        print(f"unroll {args.command}: internal error ({type(exc).__name__}: "
              f"{printable(str(exc))[:200]}); this is a bug in Unroll — details in {log}",
              file=sys.stderr)
        return EXIT_BUG


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename is not None:
        return f"{exc.filename}: {exc.strerror or exc}"
    return str(exc) or type(exc).__name__


def _bug_report(argv) -> str:
    """Write the traceback of an unexpected failure to a log file; its path."""
    import tempfile
    import time
    import traceback
    folder = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "unroll"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        folder = Path(tempfile.gettempdir())
    path = folder / f"crash-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    try:
        path.write_text(f"unroll {__version__}\nargv: {argv!r}\n\n{traceback.format_exc()}"
                        f"\nwhat libraries printed:\n{noise()}")
    except OSError:
        return "(no log: cannot write one)"
    return str(path)


def _is_utf8(text: str) -> bool:
    """False for an argument whose bytes were not UTF-8 (Python keeps them as surrogates):
    such text cannot be stored in a world or shown."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


# Text that is stored in a world or looked up in one (paths may be any bytes: not these).
TEXT_ARGUMENTS = {"title", "prompt", "negative_prompt", "from", "id"}

# Numeric options, checked before any work starts: (lowest, highest), None = unbounded.
# (--step and --camera-height are the geometry's own checks: warp.check_step, Proxy.make.)
RANGES = {"yaw": (None, None), "x": (-MAX_POSITION, MAX_POSITION),
          "y": (-MAX_POSITION, MAX_POSITION),
          "strength": (0.0, 1.0), "guidance": (0.0, 100.0),
          "steps": (1, 1000), "rings": (0, 100), "seed": (0, 2**63 - 1),
          "max_triangles": (1, 10**9), "max_points": (1, 10**9), "port": (0, 65535)}


def check_arguments(args) -> None:
    import math
    for name, value in vars(args).items():
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, float) and not math.isfinite(v):
                raise CliError(f"--{name.replace('_', '-')} must be a finite number, got {v}")
        if name in TEXT_ARGUMENTS and isinstance(value, str) and not _is_utf8(value):
            flag = name if name == "id" else "--" + name.replace("_", "-")
            raise CliError(f"{flag} is not valid UTF-8 text ({printable(value)})")
    if getattr(args, "camera_height", None) is not None:
        from ..warp import camera_height_problem
        if problem := camera_height_problem(args.camera_height):
            raise CliError(f"--camera-height: {problem}")
    for name, (lo, hi) in RANGES.items():
        value = getattr(args, name, None)
        if value is None:
            continue
        flag = "--" + name.replace("_", "-")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise CliError(f"{flag} must be between {lo:g} and {hi:g}, got {value}")
    width = getattr(args, "width", None)
    if width is not None and (not 64 <= width <= 16384 or width % 2):
        raise CliError(f"--width must be even and between 64 and 16384, got {width}")
    if args.command in ("warp", "demo", "restore", "reheal"):
        from ..world.images import check_writable_suffix
        for path in (args.out, getattr(args, "stretch", None) if args.command == "warp"
                     else None):
            if path is not None:
                check_writable_suffix(path)  # before the work: OutputError names the suffix
                _check_output_place(Path(path))


def _check_output_place(path: Path) -> None:
    """An output file's place, checked before the work: not a folder, in one that exists."""
    if path.is_dir():
        raise CliError(f"{path}: is a folder; name the image file to write")
    if not path.parent.is_dir():
        raise CliError(f"{path}: the folder {path.parent} does not exist")


def cmd_warp(args) -> int:
    import numpy as np

    from ..world import depth, images
    from .. import warp
    from ..geometry.reprojection import reproject_panorama
    if args.proxy == "depth":
        if not args.depth:
            raise CliError("--proxy depth needs --depth D.npy (or .exr)")
        if args.out_depth and Path(args.out_depth).suffix.lower() not in depth.SUFFIXES:
            raise CliError(f"{args.out_depth}: depth is written as .npy or .exr")
    else:
        for flag in ("depth", "holes", "out_depth"):
            if getattr(args, flag):
                raise CliError(f"--{flag.replace('_', '-')} needs --proxy depth")
    pano = images.load_panorama(args.src)
    d = depth.load_depth(args.depth, pano.shape) if args.proxy == "depth" else None
    out = reproject_panorama(pano, args.yaw, args.step, args.proxy, args.camera_height, d)
    _write_image(args.out, out.image)
    if args.stretch:
        _write_image(args.stretch, warp.stretch_to_image(out.stretch))
    if args.holes:
        _write_image(args.holes, np.where(out.holes, 255, 0).astype(np.uint8))
    if args.out_depth and out.depth is not None:  # --out-depth goes with --proxy depth
        depth.save_depth(args.out_depth, out.depth)
    if out.geometry == "depth":
        print(f"{out.holes.mean() * 100:.2f} % of the panorama is holes")
    return 0


def _write_image(path, image) -> None:
    from ..world import images
    try:
        images.save_image(path, image)
    except (OSError, ValueError) as exc:
        raise CliError(f"{path}: cannot write ({exc})") from None


def cmd_demo(args) -> int:
    from ..geometry import synth
    ss = synth.DEMO_SUPERSAMPLE if args.supersample is None else args.supersample
    if not 1 <= ss <= 4:
        raise CliError("--supersample must be 1 to 4")
    render = synth.render_demo(args.x, args.y, args.width, args.seed, supersample=ss)
    _write_image(args.out, render.image)
    return 0


def cmd_new(args) -> int:
    from ..world import document
    from ..ops import worlds
    path = Path(args.world)
    if path.exists() and not args.force:
        raise CliError(f"{path}: already exists (use --force to replace it)")
    if (args.depth or args.depth_model) and not args.image:
        raise CliError("--depth and --depth-model go with --image (the demo has its own depth)")
    if args.image:
        world = worlds.world_from_image(args.image, args.title, args.prompt or "")
        _give_depth(world, args)
    elif args.model:
        if not args.prompt:
            raise CliError("--model generates the first panorama from --prompt; give one")
        from ..restoration.restore import RestoreSettings
        settings = RestoreSettings(backend="diffusion", negative_prompt=args.negative_prompt,
                                   steps=args.steps, guidance=args.guidance, seed=args.seed)
        world = worlds.world_from_prompt(args.prompt, args.model, args.width, settings,
                                        args.title, _TerminalProgress("generating"))
    else:
        world = worlds.demo_world(args.width, title=args.title or "Demo world")
        if args.prompt is not None:
            world.prompt = args.prompt
    if args.camera_height is not None:
        world.set_camera_height(args.camera_height)
    _saved(document.save_world, world, path).close()
    print(f"created {path} with scene {world.start}")
    return 0


def _give_depth(world, args) -> None:
    """The first scene's depth from --depth (exact) or --depth-model (estimated)."""
    from ..world import depth
    from ..world.model import ImageRef
    scene = world.scenes[world.start]
    pano = scene.panorama.get()
    if args.depth:
        d, origin = depth.load_depth(args.depth, pano.shape), "exact"
    elif args.depth_model:
        from ..restoration.depth_model import estimate_depth, load_depth_model
        model = load_depth_model(args.depth_model)
        progress = _TerminalProgress("estimating depth", "view")
        try:
            height = args.camera_height if args.camera_height is not None else \
                DEFAULT_CAMERA_HEIGHT
            d, origin = estimate_depth(model, pano, height, progress), "estimated"
        finally:
            progress.close()
    else:
        return
    world.update_scene(scene.id, depth=ImageRef(d), depth_origin=origin)


def _saved(save, world, path, document=None):
    import sqlite3

    from ..world.document import WorldFileError
    try:
        return save(world, path, document, lock=document is None, program="unroll")
    except (OSError, sqlite3.Error) as exc:
        raise WorldFileError(path, f"cannot save ({exc}); the file on disk is unchanged") \
            from None


def _spawn_settings(args, world=None):
    from ..restoration.restore import RestoreSettings
    return RestoreSettings(backend=args.backend,
                           prompt=args.prompt or (world.prompt if world else ""),
                           strength=args.strength, seed=args.seed, steps=args.steps,
                           model=args.model, negative_prompt=args.negative_prompt,
                           guidance=args.guidance, scheduler=args.scheduler)


def _tqdm():
    """tqdm's bar class, without its monitor thread (it outlives the command in a process
    that runs several, such as the tests; the bars here are updated by the work itself)."""
    from tqdm import tqdm
    tqdm.monitor_interval = 0
    return tqdm


class _TerminalProgress:
    """A progress(done, total) callback drawing a tqdm bar on stderr; `close()` at the end
    (it also closes itself when done reaches total)."""

    def __init__(self, label: str, unit: str = "step"):
        self.label, self.unit = label, unit
        self.bar: Any = None  # a tqdm bar, made at the first report

    def __call__(self, done, total) -> None:
        tqdm = _tqdm()
        if self.bar is None:
            self.bar = tqdm(total=total, desc=self.label, unit=self.unit, file=sys.stderr)
        self.bar.total = total
        self.bar.update(done - self.bar.n)
        if done >= total:
            self.bar.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def cmd_restore(args) -> int:
    import numpy as np

    from ..world import images
    from .. import warp
    from ..restoration.restore import get_restorer, resolve_backend
    image = images.load_panorama(args.src)
    if args.stretch:
        raw = images.load_panorama(args.stretch)[:, :, 0]
        if raw.shape != image.shape[:2]:
            raise CliError(f"{args.stretch}: the stretch map is {raw.shape[1]}×{raw.shape[0]}, "
                           f"the panorama {image.shape[1]}×{image.shape[0]}")
        stretch = warp.stretch_from_image(raw)
    else:
        stretch = np.full(image.shape[:2], 0.5, np.float32)
    settings = _spawn_settings(args)
    backend = resolve_backend(args.backend)
    out = get_restorer(backend).restore(image, stretch, settings,
                                        _TerminalProgress(f"restoring ({backend})"))
    _write_image(args.out, out)
    return 0


def cmd_depth(args) -> int:
    from ..world import depth, images
    from ..restoration.depth_model import estimate_depth, load_depth_model
    if Path(args.src).suffix.lower() == ".world":
        return _depth_of_world(args)
    for flag in ("all", "scene", "replace", "check"):
        if getattr(args, flag):
            raise CliError(f"--{flag} goes with a world file (W.world)")
    if args.out is None:
        raise CliError("name the depth file to write (OUT.npy or OUT.exr)")
    if Path(args.out).suffix.lower() not in depth.SUFFIXES:
        raise CliError(f"{args.out}: depth is written as .npy or .exr")
    pano = images.load_panorama(args.src)
    model = load_depth_model(_depth_model_spec(args))
    print(f"depth model {model.describe()}", file=sys.stderr)
    progress = _TerminalProgress("estimating depth", "view")
    try:
        height = DEFAULT_CAMERA_HEIGHT if args.camera_height is None else args.camera_height
        d = estimate_depth(model, pano, height, progress)
    finally:
        progress.close()
    depth.save_depth(args.out, d)
    print(args.out)
    return 0


def _depth_model_spec(args) -> str:
    """--model, else UNROLL_DEPTH_MODEL, else the one installed depth model."""
    spec = args.model or os.environ.get("UNROLL_DEPTH_MODEL")
    if spec:
        return spec
    from ..restoration import model_store
    names = [m.name for m in model_store.installed() if m.task == "depth"]
    if len(names) == 1:
        return names[0]
    if names:
        raise CliError(f"say which depth model: --model {' or '.join(names)}")
    raise CliError("no depth model: pass --model NAME|M.onnx or set UNROLL_DEPTH_MODEL "
                   "(`unroll models get depth-anything-v2-small` installs one)")


def _depth_of_world(args) -> int:
    from ..world import document
    from ..ops import world_depth
    from ..restoration.depth_model import load_depth_model
    if args.out is not None:
        raise CliError(f"{args.out}: a world's depth is kept in the world; give no output")
    if args.check:
        return _check_world_depth(args)
    if not args.all and not args.scene:
        raise CliError("say which scenes: --all (every scene without depth) or --scene ID")
    spec = _depth_model_spec(args)
    args.world = args.src   # _opened's name for it
    with _opened(args) as (world, doc):
        order = world_depth.plan(world, None if args.all else args.scene, args.replace)
        if not order:
            print(f"{args.src}: every scene has depth (--replace estimates again those "
                  "estimated before)")
            return 0
        model = load_depth_model(spec)
        print(f"depth model {model.describe()}", file=sys.stderr)
        height = world.camera_height if args.camera_height is None else args.camera_height
        progress = _TerminalProgress(f"estimating {len(order)} scene(s)", "view")
        try:
            results = world_depth.estimate_world(world, model, order, height, progress)
        finally:
            progress.close()
        world_depth.apply(world, results, Path(spec).name if "/" in spec else spec)
        _saved(document.save_world, world, doc.path, doc)
    for r in results:
        print(printable(f"{r.id}: {_agreement(r.check())}"))
    return 0


def _check_world_depth(args) -> int:
    """`unroll depth W --check [--scene ID …]`: each scene's depth measured against its
    neighbours' again and kept; those past the limit are said on stderr too."""
    from ..world import document
    from ..ops import world_depth
    if args.all or args.replace or args.model:
        raise CliError("--check measures the depth the scenes have: it goes without --all, "
                       "--replace and --model")
    args.world = args.src
    with _opened(args) as (world, doc):
        for sid in args.scene or ():
            if world.scene(sid).depth is None:
                raise CliError(f"{args.src}: scene {sid!r} has no depth to check")
        ids = args.scene or [s.id for s in world.scenes.values() if s.depth is not None]
        if not ids:
            print(f"{args.src}: no scene has depth to check")
            return 0
        for sid in ids:
            world_depth.record(world, sid)
        _saved(document.save_world, world, doc.path, doc)
    disagreeing = 0
    for sid in ids:
        check = world.scene(sid).lineage.depth_check
        disagreeing += world_depth.flagged(check) is not None
        print(printable(f"{sid}: {_agreement(check)}"))
    if disagreeing:
        print(f"{disagreeing} scene(s) disagree with their neighbours by more than "
              f"{100 * world_depth.DISAGREEMENT_LIMIT:.0f} %", file=sys.stderr)
    return 0


def _agreement(check: dict) -> str:
    """"agrees with s1, s2 within 3.1 % (was 12.0 %)": a depth check for people."""
    from ..ops.world_depth import flagged
    if check.get("disagreement") is None:
        if check.get("model"):
            return "estimated (no neighbour with depth to agree with; scaled by the floor)"
        return "no neighbour with depth sees enough of it to check it"
    before = check.get("disagreement_before")
    if (off := flagged(check)) is not None:
        return (f"disagrees with its neighbours: {100 * off:.0f} % (median, against "
                f"{', '.join(check['references'])})")
    return (f"agrees with {', '.join(check['references'])} within "
            f"{100 * check['disagreement']:.1f} % (median)"
            + (f", {100 * before:.1f} % before alignment" if before is not None else ""))


def _check_depth(world, scene):
    """A new scene's depth checked against its neighbours' (kept in its lineage)."""
    from ..ops import world_depth
    if scene.depth is not None:
        try:
            world_depth.record(world, scene.id)
        except (UnrollError, OSError) as exc:   # a neighbour's depth unreadable: it stands
            print(printable(f"warning: {scene.id}'s depth was not checked: {exc}"),
                  file=sys.stderr)
    return world.scene(scene.id)


def cmd_scene(args) -> int:
    import numpy as np

    from ..world import depth, document
    from .. import warp
    wanted = [k for k in ("panorama", "distorted", "stretch", "depth", "holes")
              if getattr(args, k)]
    if not wanted:
        raise CliError("say what to write: --panorama, --distorted, --stretch, --depth or "
                       "--holes")
    if args.depth and Path(args.depth).suffix.lower() not in depth.SUFFIXES:
        raise CliError(f"{args.depth}: depth is written as .npy or .exr")
    world, doc = document.open_world(args.world, read_only=True)
    try:
        scene = world.scene(args.id)
        missing = [k for k in wanted if scene.image(k) is None]
        if missing:
            raise CliError(f"{args.world}: scene {args.id} has no {' and no '.join(missing)}")
        for kind in wanted:
            ref = scene.image(kind)
            assert ref is not None  # checked above
            image = ref.get()
            out = getattr(args, kind)
            if kind == "depth":
                depth.save_depth(out, image)
                continue
            if kind == "stretch":
                image = warp.stretch_to_image(image)
            elif kind == "holes":
                image = np.where(image, 255, 0).astype(np.uint8)
            _write_image(out, image)
            print(out)
    finally:
        doc.close()
    return 0


@contextmanager
def _opened(args, change: bool = True):
    """The world of `args.world` and its document for a read–modify–write, its writer lock
    held throughout (with `change=False`, only read), closed however the work ends."""
    from ..world import document
    if not change:
        world, doc = document.open_world(args.world)
    else:
        world, doc = document.open_world(args.world, lock=True,
                                         program=f"unroll {args.command}")
        if doc.read_only:
            doc.close()
            raise CliError(f"{args.world}: cannot be changed here (read-only file or folder)")
    try:
        yield world, doc
    finally:
        doc.close()


def cmd_spawn(args) -> int:
    from ..world import document
    from ..ops import spawn
    with _opened(args) as (world, doc):
        request = spawn.SpawnRequest.asked(world, world.scene(args.source), args.yaw,
                                           args.step, args.proxy, args.camera_height,
                                           settings=_spawn_settings(args, world),
                                           title=args.title, sources=args.sources,
                                           replace=args.replace)
        try:
            job = spawn.prepare_spawn(world, request)
        except spawn.PlaceTaken as exc:
            raise CliError(f"{args.world}: {exc}; --replace makes a new version of it") \
                from None
        if job.replaces:
            print(printable(f"{job.replaces}: a new version, spawned at its own place (yaw "
                            f"{job.request.yaw:g}°, step {job.request.step:g} from "
                            f"{args.source})"), file=sys.stderr)
        scene = spawn.apply_spawn(world, job.run(), grid_neighbours=True)  # as the editor does
        _check_depth(world, scene)
        _saved(document.save_world, world, doc.path, doc)
    print(scene.id)
    return 0


def cmd_add(args) -> int:
    from ..world import depth, document, images
    from ..ops import placing, spawn
    pano = images.load_panorama(args.image)
    known_depth = depth.load_depth(args.depth, pano.shape) if args.depth else None
    with _opened(args) as (world, doc):
        try:
            scene, pairs = placing.place_known(
                world, pano, args.at, args.title or Path(args.image).stem,
                f"import:{Path(args.image).name}", known_depth,
                encoded=images.source_bytes(Path(args.image), pano))
        except spawn.PlaceTaken as exc:
            raise CliError(f"{args.world}: {exc}") from None
        _check_depth(world, spawn.add_placed(world, scene, pairs))
        _saved(document.save_world, world, doc.path, doc)
    print(scene.id)
    return 0


def cmd_reheal(args) -> int:
    from ..world import document, images
    from ..ops import fusion, spawn
    with _opened(args, change=not args.out) as (world, doc):
        try:
            request = spawn.reheal_request(world, args.id, _spawn_settings(args, world),
                                           args.proxy, args.camera_height, args.original)
        except spawn.OriginalScene as exc:
            raise CliError(f"{args.world}: {exc}; --original does it anyway") from None
        if args.original and spawn.is_original(world.scene(args.id)):
            print(printable(f"warning: {args.id} is an original panorama; its new version is "
                            "a synthesis (the original stays as the previous version)"),
                  file=sys.stderr)
        result = spawn.prepare_spawn(world, request).run()
        shares = fusion.describe(result.sources)
        if args.out:
            images.save_image(args.out, result.panorama)
        else:
            spawn.apply_spawn(world, result)
            _saved(document.save_world, world, doc.path, doc)
    print(printable(f"{args.id}: new version from {shares or request.parent}"
                    + (f" written to {args.out}" if args.out else "")))
    return 0


def cmd_grow(args) -> int:
    tqdm = _tqdm()

    from ..world import document
    from ..ops import grow_plan, grow_runner, spawn
    from ..ops.model_files import models_for
    if args.rings < 0:
        raise CliError("--rings must be ≥ 0")
    if args.workers is not None and args.workers < 1:
        raise CliError("--workers must be ≥ 1")
    with _opened(args) as (world, doc):
        asked = args.step if args.step is not None else grid_step(world)
        step, geometry = spawn.check_spawn(asked, args.proxy, args.camera_height, world)
        centre = args.source or world.start
        if centre is None:
            raise CliError(f"{args.world}: the world has no scenes to grow from")
        settings = _spawn_settings(args, world)
        elsewhere = args.ray is not None or (args.workers or 1) > 1
        schedule = grow_plan.GrowSchedule(world, centre, args.rings, step, geometry.proxy,
                                          geometry.camera_height, settings, args.sources,
                                          models=models_for(settings) if elsewhere else ())
        bar = tqdm(total=schedule.total, desc="growing", unit="scene", file=sys.stderr,
                   disable=not schedule.total)

        def step_progress(done, steps):
            bar.set_postfix_str(f"step {done}/{steps}")

        def progress(p):
            last = f", last {p.seconds:.1f} s" if p.seconds is not None else ""
            bar.set_postfix_str(f"{len(p.in_flight)} in flight{last}")

        def place(grown):   # (its depth was checked in the worker)
            spawn.add_placed(world, *grown.placed(world))
            # Saved after every scene: an interrupted grow resumes where it stopped.
            _saved(document.save_world, world, doc.path, doc)
            world.scene_at(grown.step.parent_cell).panorama.release()
            bar.update()

        executor = grow_runner.executor_for(   # (nothing to grow: no workers, no Ray)
            args.workers or (0 if args.ray else 1) if schedule.total else 1,
            args.ray if schedule.total else None, settings=settings,
            spawn_progress=step_progress if settings.backend == "diffusion" else None)
        try:
            report = grow_runner.run_grow(schedule, executor, place, progress)
        finally:
            bar.close()  # a failed grow too: its bar would stay open
    for why in report.blocked:
        print(printable(f"skipped {why}"), file=sys.stderr)
    for why in report.failures():
        print(printable(f"failed {why} (tried {1 + grow_runner.RETRIES} times)"),
              file=sys.stderr)
    others = report.planned - report.made - len(report.blocked) - len(report.failed)
    skipped = f" ({others} place(s) held by off-grid scenes or beyond a skipped one)" \
        if others > 0 else ""
    walled = f", {len(report.blocked)} skipped: a surface in the way" if report.blocked else ""
    failed = f", {len(report.failed)} failed (a rerun tries them again)" if report.failed \
        else ""
    print(f"{report.made} new scene(s){skipped}{walled}{failed}; the world has "
          f"{len(world.scenes)}")
    return 1 if report.failed else 0


def cmd_export(args) -> int:
    from .. import tours
    fmt = args.format or {".glb": "glb", ".ply": "ply"}.get(Path(args.out).suffix.lower(), "web")
    options = _mesh_options(args, fmt)
    if args.max_width is not None and args.max_width < 64:
        raise CliError("--max-width must be at least 64")
    with _opened(args, change=False) as (world, _):
        progress = _TerminalProgress("exporting", "scene")
        try:
            out = tours.export_world(world, args.out, fmt, args.zip, args.max_width,
                                     progress, overwrite=args.force, mesh_options=options)
        except tours.mesh_export.NoDepthToExport as exc:
            raise CliError(f"{args.world}: {exc}: --proxies") from None
        finally:
            progress.close()
    _export_notes(world, fmt, out, args.proxies)
    print(out)
    return 0


def _mesh_options(args, fmt: str):
    """The 3-D export's options; each only with the format it is for."""
    from ..tours import MODEL_FORMATS, MeshOptions
    for flag, formats in (("max_triangles", ("glb",)), ("max_points", ("ply",)),
                          ("proxies", MODEL_FORMATS)):
        if getattr(args, flag) not in (None, False) and fmt not in formats:
            raise CliError(f"--{flag.replace('_', '-')} is for --format "
                           f"{' or '.join(formats)}")
    if fmt == "ply" and args.max_width is not None:
        raise CliError("--max-width is for tours and glb textures; ply points keep their "
                       "pixels' colours")
    defaults = MeshOptions()
    return MeshOptions(max_triangles=args.max_triangles or defaults.max_triangles,
                       max_points=args.max_points or defaults.max_points,
                       proxies=args.proxies)


def _export_notes(world, fmt: str, out, proxies: bool) -> None:
    """What a user should know about an export just written (stderr)."""
    from ..tours import MODEL_FORMATS, NEEDS_SERVER, mesh_export
    if fmt in NEEDS_SERVER:
        print(f"note: {fmt.capitalize()} loads its images by URL, which browsers refuse "
              f"from file://; look at it with: unroll serve {out}", file=sys.stderr)
    missing = mesh_export.scenes_without_depth(world)
    if fmt in MODEL_FORMATS and missing and not proxies:
        print(printable(f"note: {len(missing)} scene(s) without depth left out "
                        f"({', '.join(missing[:8])}{', …' if len(missing) > 8 else ''}); "
                        "--proxies adds their floor proxies"), file=sys.stderr)


def cmd_serve(args) -> int:
    import threading
    import webbrowser

    from .serve import make_server
    server = make_server(args.bundle, args.port)
    try:
        print(f"serving {printable(str(args.bundle))} at {server.url} (Ctrl+C stops)", flush=True)
        if server.site.note():
            print(printable(f"note: {server.site.note()}"), file=sys.stderr)
        if not args.no_browser:
            # On a thread: a browser slow to start (or a text one that keeps the
            # terminal) must not keep the server from answering it.
            threading.Thread(target=webbrowser.open, args=(server.url,), daemon=True).start()
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            print("stopped", file=sys.stderr)
    finally:
        server.server_close()
    return 0


def cmd_import(args) -> int:
    from ..world import document
    from .. import tours
    path = Path(args.world)
    if path.exists() and not args.force:
        raise CliError(f"{path}: already exists (use --force to replace it)")
    sources = args.source
    world = tours.import_tour(sources[0] if len(sources) == 1 else sources)
    if args.title:
        world.title = args.title
    _saved(document.save_world, world, path).close()
    print(f"created {path}: {len(world.scenes)} scene(s), {len(world.links)} link(s)")
    return 0


def world_info(world) -> dict:
    """The stable JSON description of a world (`unroll info --json`)."""
    from ..ops.world_depth import flagged
    scenes = []
    for s in world.scenes.values():
        w, h = s.size
        lin = s.lineage
        scenes.append({
            "id": s.id, "title": s.title, "prompt": s.prompt,
            "position": [s.position[0], s.position[1]],
            "cell": list(s.cell) if s.cell is not None else None,
            "width": w, "height": h, "parent": lin.parent, "yaw": lin.yaw, "step": lin.step,
            "proxy": lin.proxy, "camera_height": lin.camera_height, "backend": lin.backend,
            "settings": lin.settings, "seed": lin.seed, "seconds": lin.seconds,
            "source": lin.source, "has_distorted": s.distorted is not None,
            "depth": (s.depth_origin or "exact") if s.depth is not None else None,
            "sources": [dict(src) for src in lin.sources],
            "depth_check": dict(lin.depth_check) or None,
            "depth_disagrees": flagged(lin.depth_check) is not None,
        })
    links = [{"from": l.source, "to": l.target, "yaw": l.yaw, "distance": l.distance}
             for l in world.links.values()]
    return {"title": world.title, "prompt": world.prompt, "start": world.start,
            "camera_height": world.camera_height, "grid_spacing": world.grid_spacing,
            "scenes": scenes, "links": links}


def cmd_info(args) -> int:
    from ..world import document
    world, doc = document.open_world(args.world)
    doc.close()
    info = world_info(world)
    if args.json:
        print(json.dumps(info, indent=2, ensure_ascii=False))
        return 0
    print(printable(f"{info['title']} — {len(info['scenes'])} scene(s), "
                    f"{len(info['links'])} link(s), start {info['start']}"))
    if info["prompt"]:
        print(printable(f"prompt: {info['prompt']}"))
    spacing = info["grid_spacing"]
    print("grid spacing " + (f"{spacing:g}" if spacing is not None else
                             "not set yet (the first spawn onto a cell sets it)"))
    if doc.left_grid:
        print(printable(f"  saved before worlds had one spacing: {', '.join(doc.left_grid)} "
                        "stand off it and show as off-grid"))
    for s in info["scenes"]:
        cell = f"cell {s['cell'][0]:+d},{s['cell'][1]:+d}" if s["cell"] else "off-grid"
        made = "root" if s["parent"] is None else (
            f"from {s['parent']} yaw {_number(s['yaw'], '.1f')} step "
            f"{_number(s['step'], '.2f')} {s['proxy']} / {s['backend']}")
        if s["sources"]:
            made += " fused " + "+".join(f"{src['id']}:{abs(100 * src['share']):.0f}%"
                                         for src in s["sources"])
        print(printable(f"  {s['id']:>5}  {s['title'][:32]:32}  {cell:14} "
                        f"({s['position'][0]:+.2f}, {s['position'][1]:+.2f})  "
                        f"{s['width']}×{s['height']}  {made}"))
        if s["depth"]:
            print(printable(f"         depth {s['depth']}"
                            + (f": {_agreement(s['depth_check'])}" if s["depth_check"] else "")))
    for l in info["links"]:
        print(printable(f"  link {l['from']} → {l['to']}  yaw {l['yaw']:.1f}  "
                        f"distance {l['distance']:.2f}"))
    _print_grid(info["scenes"])
    return 0


def _number(value, spec: str) -> str:
    """A lineage number as text; "?" where the file left it out."""
    return "?" if value is None else format(value, spec)


def _print_grid(scenes) -> None:
    cells = {tuple(s["cell"]): s["id"] for s in scenes if s["cell"]}
    if not cells or len(cells) > 400:
        return
    cols = [c for c, _ in cells]
    rows = [r for _, r in cells]
    if max(cols) - min(cols) > 40 or max(rows) - min(rows) > 40:
        return  # too spread out to draw on a terminal
    print("grid (north up):")
    for r in range(min(rows), max(rows) + 1):
        print(printable("   " + " ".join(f"{cells.get((c, r), '·'):>4}"
                                         for c in range(min(cols), max(cols) + 1))))


# Each subcommand's work, by the name the parser gives it.
COMMANDS: dict[str, Callable[[Any], int]] = {
    "warp": cmd_warp, "demo": cmd_demo, "new": cmd_new, "restore": cmd_restore,
    "depth": cmd_depth, "scene": cmd_scene, "models": models_cli.cmd_models, "spawn": cmd_spawn,
    "add": cmd_add, "reheal": cmd_reheal, "grow": cmd_grow, "export": cmd_export,
    "serve": cmd_serve, "import": cmd_import, "info": cmd_info}
