"""Time of one exploration step per utility, and a whole frontier episode; prints JSON.

    python eval/bench_step.py [--scene washington2] [--steps 12] [--utilities frontier,oracle,...]
                              [--episode-scene washington2] [--episode-steps 200] [--skip-episode]

A step is render + integrate + score + select, at 640 x 480 with the mapping room's default ray
reduction, r = 0.4 m, lazy evaluation on (the issue's target settings; the JSON states them).
Each utility runs a short greedy episode; the first ``--warmup`` steps (JIT compilation, the
first large candidate batch) are left out of the means. Timings depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TARGETS_S = {
    "frontier": 0.061, "proximity_count": 0.59, "average_entropy": 0.84, "occlusion_aware": 0.84,
    "unobserved_voxel": 0.84, "rear_side_voxel": 0.84, "rear_side_entropy": 0.84,
    "vasquez_gomez_area_factor": 0.84, "oracle": 0.3, "learned": 0.057, "random": None,
}
EPISODE_TARGET_S = 20.0


def step_times(scene: str, utility: str, steps: int, warmup: int, camera, checkpoint) -> dict:
    from l2s_mj.episode import EpisodeConfig, run_episode

    config = EpisodeConfig(scene=scene, utility=utility, steps=steps, camera=camera, checkpoint=checkpoint)
    trace = run_episode(config)
    phases = {phase: np.asarray(times[warmup:]) for phase, times in trace.phase_times.items()}
    total = sum(phases.values())
    result = {
        "step_s": float(total.mean()),
        "step_s_max": float(total.max()),
        "phases_s": {phase: float(values.mean()) for phase, values in phases.items()},
        "mean_candidates": float(np.mean(trace.candidate_counts[warmup:])),
        "lazy": trace.lazy,
        "steps_timed": int(len(total)),
        "target_s": TARGETS_S.get(utility),
    }
    if result["target_s"] is not None:
        result["meets_target"] = result["step_s"] <= result["target_s"]
    return result


def main(argv=None) -> int:
    from l2s_mj.geometry import CameraSpec
    from l2s_mj.utilities import UTILITIES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="washington2")
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--utilities", default=",".join(u for u in UTILITIES if u != "learned"))
    parser.add_argument("--checkpoint", default=None, help="weights for the learned utility")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--episode-scene", default="washington2")
    parser.add_argument("--episode-steps", type=int, default=200)
    parser.add_argument("--skip-episode", action="store_true")
    args = parser.parse_args(argv)

    from l2s_mj.episode import EpisodeConfig, run_episode
    from l2s_mj.errors import L2SError

    camera = CameraSpec(args.width, args.height, 90.0)
    config = EpisodeConfig(scene=args.scene, utility="frontier")
    utilities = [name for name in args.utilities.split(",") if name]
    if "learned" in utilities and not args.checkpoint:
        utilities.remove("learned")
    report = {
        "settings": {
            "scene": args.scene, "width": camera.width, "height": camera.height, "hfov_deg": camera.hfov_deg,
            "ray_bin_deg": config.ray_bin_deg,
            "ray_reduction": "none (every pixel)" if config.ray_bin_deg is None else f"{config.ray_bin_deg} deg bins",
            "voxel_size_m": 0.4, "lazy": True,
            "utility_stride": config.utility_stride, "steps": args.steps, "warmup_steps_excluded": args.warmup,
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                        "load_average": list(os.getloadavg())},
        },
        "utilities": {},
    }
    try:
        for utility in utilities:
            report["utilities"][utility] = step_times(args.scene, utility, args.steps, args.warmup, camera,
                                                      args.checkpoint)
            print(f"{utility}: {report['utilities'][utility]['step_s']:.3f} s/step", file=sys.stderr)
        if not args.skip_episode:
            start = time.perf_counter()
            trace = run_episode(EpisodeConfig(scene=args.episode_scene, utility="frontier",
                                              steps=args.episode_steps, camera=camera))
            wall = time.perf_counter() - start
            report["frontier_episode"] = {
                "scene": args.episode_scene, "steps": args.episode_steps, "wall_s": wall,
                "episode_loop_s": trace.wall_seconds, "efficiency": trace.efficiency,
                "collisions": trace.collisions, "lazy": trace.lazy,
                "target_s": EPISODE_TARGET_S, "meets_target": wall <= EPISODE_TARGET_S,
            }
    except L2SError as error:
        print(f"bench_step: error: {error}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
