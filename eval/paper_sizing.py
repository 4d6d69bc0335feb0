"""How many core-hours `l2s bench --config paper` needs: CPU seconds of one episode per job kind.

    python eval/paper_sizing.py [--scene washington2] [--steps 200] [--out eval/results/paper_sizing.json]

Runs one episode of each utility of the paper config (its camera and length, manifest start 0 of
``--scene``) and one noise case per noise level (frontier, with its ground-truth replay), each in
a fresh process, and measures CPU seconds (user + system over all threads of that process, so
the figure is per core and holds on a busy machine). Scales them to the config's job list and
prints JSON: CPU seconds per episode kind, episodes per core-hour, and the config's total
core-hours. Steps scale about linearly, so ``--steps`` below 200 gives a cheaper estimate that the
output scales up (the candidate set grows over an episode, so this is a lower bound).
"""

from __future__ import annotations

import argparse
import resource
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from l2s_mj.sensor.noises import NOISE_FREE


def cpu_seconds(job: tuple) -> float:
    """CPU seconds of one episode (and its replay for a noise case), in this fresh process."""
    scene, utility, noise, steps, width, height = job
    from l2s_mj.episode import EpisodeConfig, replay_efficiency, run_episode
    from l2s_mj.geometry import CameraSpec

    before = resource.getrusage(resource.RUSAGE_SELF)
    trace = run_episode(EpisodeConfig(scene=scene, utility=utility, steps=steps, noise=noise,
                                      camera=CameraSpec(width, height), rerun_mesh=False))
    if noise != NOISE_FREE:
        replay_efficiency(trace)
    after = resource.getrusage(resource.RUSAGE_SELF)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None) -> int:
    from l2s_mj.benchmark import load_config
    from l2s_mj.benchmark.jobs import plan_jobs
    from l2s_mj.io import atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="washington2")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--out", type=Path, default=Path("eval/results/paper_sizing.json"))
    args = parser.parse_args(argv)
    config = load_config("paper")
    steps, camera = config.settings.steps, config.settings.camera
    kinds = [(utility, NOISE_FREE) for utility in config.utilities] + [("frontier", noise) for noise in config.noise_levels]
    seconds = {}
    for utility, noise in kinds:
        with ProcessPoolExecutor(max_workers=1) as pool:
            measured = pool.submit(cpu_seconds, (args.scene, utility, noise, args.steps, camera.width,
                                                 camera.height)).result()
        seconds[f"{utility}.{noise}"] = measured * steps / args.steps
        print(f"{utility} {noise}: {seconds[f'{utility}.{noise}']:.1f} CPU s per {steps}-step episode",
              file=sys.stderr, flush=True)
    jobs = plan_jobs(config)
    clean_mean = sum(seconds[f"{u}.{NOISE_FREE}"] for u in config.utilities) / len(config.utilities)
    total = sum(seconds[f"{j.utility}.{NOISE_FREE}"] if j.noise == NOISE_FREE else seconds[f"frontier.{j.noise}"]
                * seconds.get(f"{j.utility}.{NOISE_FREE}", clean_mean) / seconds[f"frontier.{NOISE_FREE}"] for j in jobs)
    report = {
        "config": "paper", "scene_measured": args.scene, "steps_measured": args.steps, "steps": steps,
        "camera": [camera.width, camera.height], "cpu_seconds_per_episode": seconds,
        "episodes": len(jobs), "core_hours": total / 3600.0,
        "episodes_per_core_hour": len(jobs) / (total / 3600.0),
        "note": "noise cases scale the frontier noise/clean cost ratio to each utility; Table 1's held-out "
                "datagen is not included",
    }
    print(atomic_write_json(args.out, report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
