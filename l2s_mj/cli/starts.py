"""``l2s starts make|show``: start manifests, the informative start poses every method shares."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from l2s_mj.cli.groups import command_group
from l2s_mj.errors import L2SError
from l2s_mj.io import atomic_write_text, output_file
from l2s_mj.scenes import load_scene
from l2s_mj.starts import (
    MANIFEST_FILE,
    MANIFEST_SEED,
    MANIFEST_STARTS,
    MIN_FIRST_VIEW_SURFACE,
    make_manifest,
    manifest_path,
    read_manifest,
)


def register(subparsers) -> None:
    sub = command_group(subparsers, "starts", "make and show start manifests (informative start poses)")
    make = sub.add_parser("make", help="draw informative starts of a scene and write its manifest")
    make.add_argument("--scene", required=True, help="scene name or folder")
    make.add_argument("--count", type=int, default=MANIFEST_STARTS, help=f"starts (default {MANIFEST_STARTS})")
    make.add_argument("--seed", type=int, default=MANIFEST_SEED, help=f"draw seed (default {MANIFEST_SEED})")
    make.add_argument("--min-surface", type=int, default=MIN_FIRST_VIEW_SURFACE,
                      help=f"surface voxels the first view must observe (default {MIN_FIRST_VIEW_SURFACE})")
    make.add_argument("--out", type=Path, default=None, help="manifest path (default: the scene's starts.json)")
    make.add_argument("--force", action="store_true", help="replace an existing manifest")
    make.set_defaults(func=make_command)
    show = sub.add_parser("show", help="print a scene's manifest summary, checked against the scene")
    show.add_argument("--scene", required=True, help="scene name or folder")
    show.set_defaults(func=show_command)


def make_command(args) -> int:
    scene = load_scene(args.scene)
    out = args.out if args.out is not None else manifest_path(scene)
    if out.is_dir():
        raise L2SError(f"start manifest --out {out}: is a folder; name the manifest file, e.g. {out / MANIFEST_FILE}")
    if out.exists() and not args.force:
        raise L2SError(f"start manifest {out}: exists; pass --force to replace it")
    if args.out is not None:
        output_file(out, "start manifest --out", "starts make", force=True)
    manifest = make_manifest(scene, count=args.count, seed=args.seed, min_surface=args.min_surface, progress=True)
    try:
        atomic_write_text(out, manifest.to_json())
    except OSError as error:
        raise L2SError(f"start manifest {out}: cannot write ({error.strerror})") from None
    print(json.dumps(_summary(manifest, out), indent=1))
    return 0


def show_command(args) -> int:
    scene = load_scene(args.scene)
    path = manifest_path(scene)
    manifest = read_manifest(path)
    manifest.check_scene(scene, str(path))
    print(json.dumps(_summary(manifest, path), indent=1))
    return 0


def _summary(manifest, path) -> dict:
    tried = manifest.collision_free
    return {
        "manifest": str(path), "scene": manifest.scene, "scene_digest": manifest.scene_digest,
        "seed": manifest.seed, "starts": len(manifest), "min_first_view_surface_voxels": manifest.min_surface,
        "collision_free_draws": tried, "rejected_uninformative": manifest.uninformative,
        "first_view_surface_voxels_median": float(np.median(manifest.first_view)),
        "start_height_m": {"min": float(manifest.poses[:, 2].min()), "median": float(np.median(manifest.poses[:, 2])),
                           "max": float(manifest.poses[:, 2].max())},
    }
