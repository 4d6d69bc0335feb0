"""Ray binning under depth noise: the per-bin minimum (the authors') against the median.

    python eval/bench_bin_statistic.py [--scene washington1] [--utility learned] [--noise high]
                                        [--starts 6] [--steps 100] [--workers 2]

For each statistic, runs the utility from the same starts on true depth and on noisy depth,
replays the noisy runs' viewpoints with true depth, and prints JSON: per statistic the mean
efficiency of each, their ratio (the paper's Table 4 measure, ratio of means) and the
per-episode ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from l2s_mj.executor import Executor
from l2s_mj.sensor.noises import NOISE_FREE

STATISTICS = ("min", "median")


def run_one(job: tuple) -> tuple[tuple, float]:
    """The job and its episode's efficiency (noisy runs: of their viewpoints replayed with true depth)."""
    scene, utility, noise, start, statistic, steps, width, height = job
    from l2s_mj.episode import EpisodeConfig, replay_efficiency, run_episode
    from l2s_mj.geometry import CameraSpec

    config = EpisodeConfig(scene=scene, utility=utility, steps=steps, noise=noise, start_index=start,
                           camera=CameraSpec(width, height), ray_bin_statistic=statistic)
    trace = run_episode(config)
    return job, trace.efficiency if noise == NOISE_FREE else replay_efficiency(trace)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="washington1")
    parser.add_argument("--utility", default="learned")
    parser.add_argument("--noise", default="high")
    parser.add_argument("--starts", type=int, default=6)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args(argv)
    if args.starts < 1 or args.steps < 1 or args.workers < 1:
        print("bench_bin_statistic: --starts, --steps and --workers must be >= 1", file=sys.stderr)
        return 2
    os.environ.setdefault("MUJOCO_GL", "egl")
    jobs = [(args.scene, args.utility, noise, start, statistic, args.steps, args.width, args.height)
            for statistic in STATISTICS for noise in (NOISE_FREE, args.noise) for start in range(args.starts)]
    with Executor(run_one, args.workers, label="bench_bin_statistic") as executor:
        efficiencies = dict(executor.results((job,) for job in jobs))
    results = {}
    for statistic in STATISTICS:
        clean = np.array([efficiencies[job] for job in jobs if job[4] == statistic and job[2] == NOISE_FREE])
        noisy = np.array([efficiencies[job] for job in jobs if job[4] == statistic and job[2] != NOISE_FREE])
        results[statistic] = {"noise_free_mean": float(clean.mean()), "noisy_replayed_mean": float(noisy.mean()),
                              "ratio_of_means": float(noisy.mean() / clean.mean()),
                              "per_episode_ratios": [round(float(r), 3) for r in noisy / clean]}
    settings = {key: getattr(args, key) for key in ("scene", "utility", "noise", "starts", "steps", "width", "height")}
    print(json.dumps({"settings": settings, "statistics": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
