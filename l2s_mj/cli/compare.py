"""``l2s compare``: two or more utilities from the same start, side by side in one rerun recording."""

from __future__ import annotations

import json
import re
from pathlib import Path

from l2s_mj.cli.defaults import episode_defaults
from l2s_mj.episode import EpisodeConfig, run_episode
from l2s_mj.episode_log import RUN_COLOURS, Recording, compare_blueprint
from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec
from l2s_mj.io import output_file
from l2s_mj.scenes import load_scene
from l2s_mj.utilities.plugins import utility_class

COMPARE_STEPS = 100  # shorter episodes and a smaller camera than explore's: a side-by-side look, not a run
COMPARE_WIDTH, COMPARE_HEIGHT = 320, 240


def register(subparsers) -> None:
    defaults = episode_defaults()
    compare = subparsers.add_parser("compare", help="run utilities from the same start into one .rrd, side by side")
    compare.add_argument("--scene", required=True, help="scene name or folder")
    compare.add_argument("--utilities", required=True,
                         help="comma-separated utilities (registry names, entry points or package.module:Class)")
    compare.add_argument("--start-index", type=int, default=defaults["start_index"],
                         help=f"which of the seed's start poses (default {defaults['start_index']})")
    compare.add_argument("--seed", type=int, default=defaults["seed"],
                         help=f"seed of the start poses and noise (default {defaults['seed']})")
    compare.add_argument("--steps", type=int, default=COMPARE_STEPS, help=f"episode length (default {COMPARE_STEPS})")
    compare.add_argument("--noise", default=defaults["noise"], help=f"depth noise level (default {defaults['noise']})")
    compare.add_argument("--width", type=int, default=COMPARE_WIDTH, help=f"depth image width (default {COMPARE_WIDTH})")
    compare.add_argument("--height", type=int, default=COMPARE_HEIGHT,
                         help=f"depth image height (default {COMPARE_HEIGHT})")
    compare.add_argument("--hfov", type=float, default=defaults["hfov_deg"],
                         help=f"horizontal field of view, deg (default {defaults['hfov_deg']:g})")
    compare.add_argument("--checkpoint", default=None, help="weights of the learned utility")
    compare.add_argument("--inference-dtype", default=defaults["inference_dtype"],
                         help="the learned utility's precision: auto (default: bfloat16 on a CPU with AMX or "
                              "AVX512-BF16, else float32), float32 or bfloat16")
    compare.add_argument("--no-mesh", action="store_true", help="leave the scene mesh out of the recording")
    compare.add_argument("--out", default=None,
                         help="the .rrd to write (default runs/compare-SCENE-A-B-sSEED-iSTART.rrd)")
    compare.add_argument("--force", action="store_true", help="replace an existing --out that l2s compare did not write")
    compare.set_defaults(func=compare_command)


def entity_prefix(utility: str) -> str:
    """An entity-path prefix for a utility spec (``package.module:Class`` -> ``package_module_Class/``)."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", utility) + "/"


def compare_command(args) -> int:
    utilities = [name.strip() for name in args.utilities.split(",")]
    if "" in utilities:
        raise L2SError(f"--utilities: an empty name in {args.utilities!r}; separate names by single commas")
    if len(utilities) < 2:
        raise L2SError(f"--utilities: name at least two utilities separated by commas, got {args.utilities!r}")
    prefixes = [entity_prefix(name) for name in utilities]
    if len(set(prefixes)) != len(prefixes):
        raise L2SError(f"--utilities: each utility once, got {args.utilities!r}")
    for name in utilities:
        utility_class(name)
    scene = Path(args.scene).name
    out = Path(args.out) if args.out else (
        Path("runs") / f"compare-{scene}-{'-'.join(p.rstrip('/') for p in prefixes)}-s{args.seed}-i{args.start_index}.rrd")
    if out.suffix != ".rrd":
        raise L2SError(f"--out {out}: the recording must end in .rrd")
    output_file(out, "compare: --out", "compare", args.force)
    configs = [EpisodeConfig(scene=args.scene, utility=name, steps=args.steps, seed=args.seed, noise=args.noise,
                             camera=CameraSpec(args.width, args.height, args.hfov), checkpoint=args.checkpoint,
                             inference_dtype=args.inference_dtype, start_index=args.start_index,
                             rerun_mesh=not args.no_mesh)
               for name in utilities]
    name = f"compare-{scene}-{'-vs-'.join(utilities)}-s{args.seed}-i{args.start_index}"
    recording = Recording(out, name, compare_blueprint(load_scene(args.scene), prefixes))
    try:
        traces = [run_episode(config, progress=True, recording=recording, recording_prefix=prefix,
                              recording_colour=RUN_COLOURS[index % len(RUN_COLOURS)])
                  for index, (config, prefix) in enumerate(zip(configs, prefixes))]
    except BaseException:
        recording.abort()
        raise
    recording.close()
    print(json.dumps({
        "scene": scene, "seed": args.seed, "start_index": args.start_index, "steps": args.steps, "rerun": str(out),
        "runs": [{"utility": trace.utility, "entity_prefix": prefix, "efficiency": trace.efficiency,
                  "final_obs_surf": float(trace.obs_surf[-1]), "start_pose": trace.poses[0].tolist(),
                  "inference_dtype": trace.inference_dtype}
                 for trace, prefix in zip(traces, prefixes)],
    }, indent=1))
    return 0
