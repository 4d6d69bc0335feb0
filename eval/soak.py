"""Soak test (issue 13): many short episodes back to back in one process, and a bench whose workers
are killed at random moments, then resumed. Prints JSON.

Part 1 runs ``--episodes`` episodes in this process, cycling over a few (utility, seed) cases, and
compares each trace with the same case run first in a fresh process (its "clean run"): poses,
ObsSurf curve, candidate counts and collisions must be identical. It reports resident memory at the
start, after the first cycle (warm: imports, compiled kernels, the scene) and at the end.

Part 2 runs a tiny bench once cleanly, then again into another folder while killing (SIGKILL) a
random worker, or the parent (every other kill), at a random moment, resuming after each kill until it finishes; every
episode result and the efficiency table must equal the clean run's, and no worker may outlive a
killed parent.

    python eval/soak.py --episodes 1000 > eval/results/soak.json
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
UTILITIES = ("frontier", "oracle", "random", "proximity_count")
SEEDS = (0, 1)
RESULT_KEYS = ("efficiency", "obs_surf", "collisions", "replay_efficiency")


def episode_config(utility: str, seed: int, args):
    from l2s_mj.episode import EpisodeConfig
    from l2s_mj.geometry import CameraSpec

    return EpisodeConfig(scene=args.scene, utility=utility, steps=args.steps, seed=seed,
                         camera=CameraSpec(args.width, args.height), rerun_mesh=False)


def fingerprint(trace) -> dict:
    return {"poses": np.asarray(trace.poses).tolist(), "obs_surf": np.asarray(trace.obs_surf).tolist(),
            "candidate_counts": np.asarray(trace.candidate_counts).tolist(), "collisions": trace.collisions}


def clean_run(utility: str, seed: int, args) -> dict:
    """The case run alone in a fresh interpreter."""
    command = [sys.executable, __file__, "--clean", utility, str(seed), "--scene", args.scene,
               "--steps", str(args.steps), "--width", str(args.width), "--height", str(args.height)]
    done = subprocess.run(command, capture_output=True, text=True, check=True, env=_env())
    return json.loads(done.stdout)


def rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def soak_episodes(args) -> dict:
    from l2s_mj.episode import run_episode

    cases = [(utility, seed) for seed in SEEDS for utility in UTILITIES]
    reference = {case: clean_run(*case, args) for case in cases}
    start_rss = rss_mb()
    warm_rss = None
    differing = []
    samples = []
    started = time.perf_counter()
    for index in range(args.episodes):
        case = cases[index % len(cases)]
        trace = run_episode(episode_config(*case, args))
        if fingerprint(trace) != reference[case]:
            differing.append({"episode": index, "utility": case[0], "seed": case[1]})
        if index + 1 == len(cases):
            warm_rss = rss_mb()
        if (index + 1) % 100 == 0:
            samples.append([index + 1, round(rss_mb(), 1)])
            print(f"soak: {index + 1} episodes, RSS {rss_mb():.0f} MB", file=sys.stderr, flush=True)
    end_rss = rss_mb()
    return {
        "episodes_run": args.episodes,
        "cases": [f"{utility} seed {seed}" for utility, seed in cases],
        "settings": {"scene": args.scene, "steps": args.steps, "width": args.width, "height": args.height},
        "seconds": round(time.perf_counter() - started, 1),
        "rss_start_mb": round(start_rss, 1),
        "rss_warm_mb": round(warm_rss or end_rss, 1),
        "rss_end_mb": round(end_rss, 1),
        "rss_growth_after_warmup_mb": round(end_rss - (warm_rss or end_rss), 1),
        "rss_every_100_episodes": samples,
        "differing_from_clean_run": differing,
    }


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))


def _bench(config: Path, out: Path, workers: int) -> subprocess.Popen:
    command = [sys.executable, "-m", "l2s_mj", "bench", "--config", str(config), "--out", str(out),
               "--workers", str(workers), "--quiet", "--json"]
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env())


def _workers(process) -> list:
    import psutil

    try:
        return [p for p in psutil.Process(process.pid).children(recursive=True)
                if "spawn_main" in " ".join(p.cmdline())]
    except psutil.Error:
        return []


def episode_results(out: Path) -> dict:
    results = {}
    for path in sorted(out.glob("episodes/*/*/*/result.json")):
        data = json.loads(path.read_text())
        results[str(path.parent.relative_to(out))] = {key: data.get(key) for key in RESULT_KEYS}
    return results


def soak_bench(args, folder: Path) -> dict:
    import psutil

    config = folder / "soak.toml"
    config.write_text(
        'name = "soak"\nscenes = ["%s"]\nutilities = ["oracle", "frontier", "random"]\nepisodes = 4\n'
        'steps = %d\nwidth = %d\nheight = %d\nnoise_levels = ["medium"]\nnoise_utilities = ["frontier"]\n'
        'rerun = true\n' % (args.scene, args.bench_steps, args.width, args.height))
    clean = _bench(config, folder / "clean", args.workers)
    _, stderr = clean.communicate()
    if clean.returncode:
        raise SystemExit(f"soak: clean bench failed: {stderr.strip()}")
    rng = random.Random(args.seed)
    out = folder / "killed"
    kills, rounds, orphans, exit_codes = [], 0, 0, []
    while True:
        rounds += 1
        process = _bench(config, out, args.workers)
        if len(kills) < args.kills:
            delay = rng.uniform(args.min_delay, args.max_delay)
            deadline = time.time() + delay
            workers = []
            while (time.time() < deadline or not workers) and process.poll() is None:
                time.sleep(0.05)
                workers = _workers(process)
            if process.poll() is None and workers:
                if len(kills) % 2:
                    everything = psutil.Process(process.pid).children(recursive=True)
                    process.kill()
                    _, alive = psutil.wait_procs(everything, timeout=20)
                    orphans += len(alive)
                    for leftover in alive:
                        leftover.kill()
                    kills.append({"round": rounds, "killed": "parent", "after_s": round(delay, 2)})
                else:
                    os.kill(rng.choice(workers).pid, signal.SIGKILL)
                    kills.append({"round": rounds, "killed": "worker", "after_s": round(delay, 2)})
        _, stderr = process.communicate()
        exit_codes.append(process.returncode)
        if process.returncode == 0 or rounds > args.kills + 3:
            break
    reference, resumed = episode_results(folder / "clean"), episode_results(out)
    tables = [json.loads((path / "results.json").read_text())["efficiency"] for path in (folder / "clean", out)]
    return {
        "rounds": rounds,
        "kills": kills,
        "exit_codes": exit_codes,
        "orphan_processes_after_parent_kill": orphans,
        "finished": exit_codes[-1] == 0,
        "episodes": len(reference),
        "differing_episodes": sorted(k for k in reference.keys() | resumed.keys()
                                     if reference.get(k) != resumed.get(k)),
        "efficiency_table_identical": tables[0] == tables[1],
        "leftover_temp_files": sorted(str(p.relative_to(out)) for p in out.rglob(".*.tmp")),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--scene", default="default")
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--width", type=int, default=32)
    parser.add_argument("--height", type=int, default=24)
    parser.add_argument("--bench-steps", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--kills", type=int, default=6)
    parser.add_argument("--min-delay", type=float, default=2.0)
    parser.add_argument("--max-delay", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clean", nargs=2, metavar=("UTILITY", "SEED"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.clean:
        from l2s_mj.episode import run_episode

        print(json.dumps(fingerprint(run_episode(episode_config(args.clean[0], int(args.clean[1]), args)))))
        return
    with tempfile.TemporaryDirectory(prefix="l2s-soak-") as folder:
        bench = soak_bench(args, Path(folder))
    episodes = soak_episodes(args)
    report = {"episodes": episodes, "bench": bench,
              "targets_met": episodes["rss_growth_after_warmup_mb"] < 100 and not episodes["differing_from_clean_run"]
              and bench["finished"] and not bench["differing_episodes"] and bench["efficiency_table_identical"]
              and not bench["orphan_processes_after_parent_kill"] and not bench["leftover_temp_files"]}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
