"""``l2s scenes build|import|list``: build scene folders under scenes_mjcf/."""

from __future__ import annotations

import json
import time
from pathlib import Path

from l2s_mj.cli.groups import command_group
from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec
from l2s_mj.scenes.build import BuildOptions
from l2s_mj.scenes.catalogue import SOURCES
from l2s_mj.scenes.folders import SCENES_ROOT
from l2s_mj.scenes.importer import import_scene
from l2s_mj.scenes.scene import build_scene, imported_names


def _add_build_options(parser) -> None:
    """The build options; each one left out keeps the default of ``BuildOptions``."""
    parser.add_argument("--voxel-size", type=float, help="ground-truth voxel size in metres")
    parser.add_argument("--voxel-budget", type=int, help="largest grid allowed (voxels)")
    parser.add_argument("--top-margin", type=float, help="grid height above the tallest part (m)")
    parser.add_argument("--max-height", type=float, help="cap the grid height above the ground (m)")
    parser.add_argument("--include-ground", action="store_true", default=None,
                        help="count the ground/terrain as surface voxels")
    parser.add_argument("--hull-time-limit", type=float,
                        help="stop with an error when the collision hulls take longer (s); never changes the result")
    parser.add_argument("--hfov", type=float, help="camera horizontal field of view (deg)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default scenes_mjcf/NAME)")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing scene or other folder at the output (its contents are deleted)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _options(args):
    given = {key: getattr(args, key) for key in ("voxel_size", "voxel_budget", "top_margin", "max_height",
                                                 "include_ground", "hull_time_limit")
             if getattr(args, key) is not None}
    if args.hfov is not None:
        given["camera"] = CameraSpec(hfov_deg=args.hfov)
    return BuildOptions(**given)


def _progress(args):
    """Progress lines on stdout (parts, hulls, voxelisation, the MuJoCo check), unless --quiet."""
    if args.quiet:
        return None
    started = time.perf_counter()
    return lambda text: print(f"[{time.perf_counter() - started:6.1f} s] {text}", flush=True)


def _summary(path: Path) -> str:
    meta = json.loads((path / "scene.json").read_text())
    counts = meta["counts"]
    return (f"{meta['name']}: {path} ({counts['parts']} parts, {counts['hulls']} hulls, "
            f"{counts['surface_voxels']} surface voxels, {meta['build_time_s']:.1f} s)")


def build_command(args) -> int:
    if args.all == bool(args.name):
        raise L2SError("scenes build: give one scene NAME or --all")
    names = list(SOURCES) if args.all else [args.name]
    if args.all and args.out is not None:
        raise L2SError("scenes build: --out needs a single scene NAME")
    for name in names:
        path = build_scene(name, args.out, seed=args.seed, size=args.size, options=_options(args), force=args.force,
                           progress=_progress(args))
        print(_summary(path), flush=True)
    return 0


def import_command(args) -> int:
    crop = tuple(args.crop) if args.crop else None
    path = import_scene(args.path, args.name, up=args.up, scale=args.scale, crop=crop, out_dir=args.out,
                        options=_options(args), force=args.force, progress=_progress(args))
    print(_summary(path))
    return 0


def list_command(args) -> int:
    for name in list(SOURCES) + imported_names():
        built = (SCENES_ROOT / name / "scene.json").is_file()
        print(_summary(SCENES_ROOT / name) if built else f"{name}: not built")
    return 0


def register(subparsers) -> None:
    sub = command_group(subparsers, "scenes", "build, import and list benchmark scenes")
    build = sub.add_parser("build", help="build a catalogue scene (procedural or OpenStreetMap)")
    build.add_argument("name", nargs="?", help="scene name (see `l2s scenes list`)")
    build.add_argument("--all", action="store_true", help="build every catalogue scene")
    build.add_argument("--seed", type=int, default=None, help="generator seed (procedural scenes)")
    build.add_argument("--size", type=float, default=None, help="side of the square area in metres")
    _add_build_options(build)
    build.set_defaults(func=build_command)
    imp = sub.add_parser("import", help="import a mesh file or a folder of parts as a scene")
    imp.add_argument("path", type=Path, help="OBJ, PLY, STL, OFF, GLB/GLTF or DAE file, or a folder of them")
    imp.add_argument("--name", required=True,
                     help="scene name (folder under scenes_mjcf/; then usable as --scene NAME everywhere)")
    imp.add_argument("--up", choices=("z", "y"), default="z", help="up axis of the input (default z)")
    imp.add_argument("--scale", type=float, default=1.0, help="multiply coordinates by S to get metres")
    imp.add_argument("--crop", type=float, nargs=4, metavar=("XMIN", "YMIN", "XMAX", "YMAX"),
                     help="keep parts whose centre lies in this rectangle (metres, after --up/--scale)")
    _add_build_options(imp)
    imp.set_defaults(func=import_command)
    lst = sub.add_parser("list", help="list catalogue and imported scenes")
    lst.set_defaults(func=list_command)
