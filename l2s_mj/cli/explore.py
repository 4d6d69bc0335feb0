"""``l2s explore`` (one greedy episode -> trace.json + run.rrd) and ``l2s replay`` (noise-free re-run)."""

from __future__ import annotations

import json
from pathlib import Path

from l2s_mj.cli.defaults import episode_defaults
from l2s_mj.cli.planner_options import add_planner_arguments, planner_options
from l2s_mj.episode import EpisodeConfig, Trace, replay, run_episode
from l2s_mj.geometry import CameraSpec
from l2s_mj.io import atomic_write_text, output_dir
from l2s_mj.scenes import load_scene
from l2s_mj.utilities.plugins import utility_class


def register(subparsers) -> None:
    defaults = episode_defaults()
    explore = subparsers.add_parser("explore", help="run one exploration episode with a utility")
    explore.add_argument("--scene", required=True, help="scene name or folder")
    explore.add_argument("--utility", required=True, help="utility: a registry name, an entry point of group "
                         "l2s_mj.utilities, or package.module:Class (docs/EXTENDING.md)")
    explore.add_argument("--steps", type=int, default=defaults["steps"],
                         help=f"episode length t_e (default {defaults['steps']})")
    explore.add_argument("--seed", type=int, default=defaults["seed"],
                         help=f"seed of the start poses and noise (default {defaults['seed']})")
    explore.add_argument("--start-index", type=int, default=defaults["start_index"],
                         help=f"which start pose: of the scene's manifest, or of the seed's draws "
                              f"(default {defaults['start_index']})")
    explore.add_argument("--starts", default=None,
                         help="start policy: manifest (default), informative or uniform (the paper's)")
    explore.add_argument("--noise", default=defaults["noise"], help=f"depth noise level (default {defaults['noise']})")
    explore.add_argument("--out", default=None, help="output folder (default runs/SCENE-UTILITY-sSEED); "
                         "a non-empty folder must be an earlier l2s explore output")
    explore.add_argument("--force", action="store_true",
                         help="write into a non-empty --out of other files (they are kept; one named like an "
                              "output file refuses the folder)")
    explore.add_argument("--no-lazy", action="store_true", help="score every candidate every step")
    explore.add_argument("--width", type=int, default=defaults["width"],
                         help=f"depth image width (default {defaults['width']})")
    explore.add_argument("--height", type=int, default=defaults["height"],
                         help=f"depth image height (default {defaults['height']})")
    explore.add_argument("--hfov", type=float, default=defaults["hfov_deg"],
                         help=f"horizontal field of view, deg (default {defaults['hfov_deg']:g})")
    explore.add_argument("--rerun-every", type=int, default=defaults["rerun_every"],
                         help=f"log the map at most every k steps (default {defaults['rerun_every']}: whenever it changes)")
    explore.add_argument("--log-oracle", action="store_true",
                         help="also log the oracle's scores of the same candidates and Spearman's rho (analysis "
                              "only: never used to choose)")
    explore.add_argument("--no-mesh", action="store_true", help="leave the scene mesh out of run.rrd")
    explore.add_argument("--checkpoint", default=None, help="weights of the learned utility")
    explore.add_argument("--device", default=defaults["device"],
                         help=f"torch device of the learned utility (default {defaults['device']})")
    explore.add_argument("--inference-dtype", default=defaults["inference_dtype"],
                         help="the learned utility's precision: auto (default: bfloat16 on a CPU with AMX or "
                              "AVX512-BF16, else float32), float32 or bfloat16")
    add_planner_arguments(explore)
    explore.set_defaults(func=explore_command)

    replay = subparsers.add_parser("replay", help="re-integrate a trace's viewpoints with noise-free depth")
    replay.add_argument("trace", help="trace.json written by l2s explore")
    replay.add_argument("--depth", choices=["ground_truth"], default="ground_truth",
                        help="depth used for the replay (the paper's protocol: ground_truth)")
    replay.add_argument("--scene", default=None, help="scene to replay in (default: the trace's)")
    replay.set_defaults(func=replay_command)


OUTPUT_FILES = ("trace.json", "run.rrd")


def explore_command(args) -> int:
    config = EpisodeConfig(
        scene=args.scene, utility=args.utility, steps=args.steps, seed=args.seed, noise=args.noise,
        camera=CameraSpec(args.width, args.height, args.hfov), lazy=not args.no_lazy,
        rerun_every=args.rerun_every, checkpoint=args.checkpoint, device=args.device,
        inference_dtype=args.inference_dtype,
        start_index=args.start_index, rerun_mesh=not args.no_mesh, rerun_oracle=args.log_oracle,
        **({"starts": args.starts} if args.starts else {}), **planner_options(args),
    )
    utility_class(config.utility)
    load_scene(config.scene)
    out = Path(args.out) if args.out else Path("runs") / f"{Path(args.scene).name}-{args.utility}-s{args.seed}"
    with output_dir(out, "explore", force=args.force, files=OUTPUT_FILES):
        config.rerun_path = str(out / "run.rrd")
        trace = run_episode(config, progress=True)
        atomic_write_text(out / "trace.json", trace.to_json())
    print(json.dumps({
        "scene": trace.scene, "utility": trace.utility, "seed": trace.seed, "steps": len(trace.poses) - 1,
        "efficiency": trace.efficiency, "final_obs_surf": float(trace.obs_surf[-1]),
        "collisions": trace.collisions, "lazy": trace.lazy, "planner": config.planner, "motion": config.motion,
        "path_length_m": trace.path_length_m, "path_collisions": len(trace.path_collision_steps),
        "inference_dtype": trace.inference_dtype,
        "mean_step_seconds": {phase: sum(v) / max(len(v), 1) for phase, v in trace.phase_times.items()},
        "trace": str(out / "trace.json"), "rerun": str(out / "run.rrd"),
    }, indent=1))
    print(f"lazy evaluation saved {trace.lazy['saved']} of {trace.lazy['exhaustive']} utility scores")
    return 0


def replay_command(args) -> int:
    trace = Trace.load(args.trace)
    curve = replay(trace, scene=args.scene)
    print(json.dumps({
        "trace": args.trace, "scene": trace.scene, "utility": trace.utility, "noise": trace.noise,
        "depth": args.depth, "efficiency": float(curve.sum()), "recorded_efficiency": trace.efficiency,
        "ratio": float(curve.sum() / trace.efficiency) if trace.efficiency else None,
        "final_obs_surf": float(curve[-1]),
    }, indent=1))
    return 0
