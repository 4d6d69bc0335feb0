"""How many core-hours `l2s bench --config paper` needs, old code vs new in one run: CPU seconds of
one episode per job kind.

    python eval/paper_sizing.py [--scene washington2] [--steps 100] [--repeats 1] --baseline COMMIT
                                [--kinds UTILITY.NOISE ...] [--out eval/results/paper_sizing.json]

The old path is the ``l2s_mj`` package of ``--baseline`` unpacked with ``git archive`` into a
temporary folder (as ``eval/bench_datagen.py`` does); the new one is this tree's. For each kind of
job of the paper config (its camera, manifest start 0 of ``--scene``: one episode of each utility,
and frontier with each noise level, its ground-truth replay included) the two paths run in
alternating order (old, new, then new, old for the next repeat, ...), each run a fresh process in
the environment of that path's pool workers (``WORKER_ENV``: one thread per library). A run first
runs two 2-step episodes untimed (imports, numba's cache or compilation, the renderer, and a
map whose arrays the next episode reuses, as every episode after a pool worker's first), then one
``--steps`` episode whose observer reads the process's CPU seconds (user + system over all its
threads, so the figure is per core and holds on a busy machine) at the end of every step: the
set-up up to step 0's end, the steps after it and the finish (the trace) are each timed within
the one episode, so the set-up's variance (allocating and first touching the map) stays out of
the per-step cost; a noise case's ground-truth replay is timed after it. The config's
``steps``-step episode is estimated as set-up + finish + per-step cost x steps (the candidate set
grows over an episode, so a short ``--steps`` gives a lower bound). The medians over ``--repeats``
scale to the config's job list: core-hours and episodes per core-hour of each path, and their
ratio. ``random_floor_ms`` is a random episode's render + integrate per step after step 0 (the
episode's own phase clock, wall seconds in a one-thread process), old and new, and
``random_floor_ratio`` their ratio. ``same_efficiency`` tells per kind whether both paths' timed episodes explored the same
(sum_t ObsSurf equal). Timings depend on the machine's load; the JSON records it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_datagen import unpack_baseline

ROOT = Path(__file__).resolve().parents[1]
RANDOM_KIND = "random.none"  # the floor: a random episode's render + integrate per step
CHILD = """
import json, os, resource, sys
from l2s_mj.executor import WORKER_ENV
os.environ.update(WORKER_ENV)
from l2s_mj.episode import EpisodeConfig, replay_efficiency, run_episode
from l2s_mj.geometry import CameraSpec
a = json.loads(sys.argv[1])


def cpu():
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class StepClock:
    def __init__(self):
        self.marks = []

    def on_step(self, state):
        self.marks.append(cpu())


def episode(steps, observer=None):
    return run_episode(EpisodeConfig(scene=a["scene"], utility=a["utility"], steps=steps, noise=a["noise"],
                                     camera=CameraSpec(a["width"], a["height"]), rerun_mesh=False), observer=observer)


episode(2)
episode(2)
clock = StepClock()
start = cpu()
trace = episode(a["steps"], clock)
end = cpu()
replay = 0.0
if a["noise"] != "none":
    before = cpu()
    replay_efficiency(trace)
    replay = cpu() - before
floor = [r + i for r, i in zip(trace.phase_times["render"][1:], trace.phase_times["integrate"][1:])]
print(json.dumps({"setup_cpu_seconds": clock.marks[0] - start, "finish_cpu_seconds": end - clock.marks[-1],
                  "step_cpu_seconds": (clock.marks[-1] - clock.marks[0]) / a["steps"],
                  "replay_cpu_seconds": replay, "cpu_seconds": end - start + replay,
                  "floor_ms": 1000.0 * sum(floor) / len(floor), "efficiency": trace.efficiency}))
"""


def run_kind(tree: Path, settings: dict) -> dict:
    """One fresh process in ``tree`` (its working directory and path): CPU seconds of the set-up and
    of the timed episode, and its efficiency."""
    env = dict(os.environ, PYTHONPATH=str(tree), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    done = subprocess.run([sys.executable, "-c", CHILD, json.dumps(settings)], env=env, cwd=tree,
                          capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"paper_sizing: {settings['utility']} {settings['noise']} in {tree} failed: "
                         f"{done.stderr.strip().splitlines()[-1:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def core_hours(seconds: dict, config, jobs) -> float:
    """The config's total CPU hours from per-kind episode seconds (noise cases scale the frontier
    noise/clean ratio to each utility)."""
    from l2s_mj.sensor.noises import NOISE_FREE

    clean_mean = sum(seconds[f"{u}.{NOISE_FREE}"] for u in config.utilities) / len(config.utilities)
    total = sum(seconds[f"{j.utility}.{NOISE_FREE}"] if j.noise == NOISE_FREE else seconds[f"frontier.{j.noise}"]
                * seconds.get(f"{j.utility}.{NOISE_FREE}", clean_mean) / seconds[f"frontier.{NOISE_FREE}"]
                for j in jobs)
    return total / 3600.0


def main(argv=None) -> int:
    from l2s_mj.benchmark import load_config
    from l2s_mj.benchmark.jobs import plan_jobs
    from l2s_mj.executor import cpu_model
    from l2s_mj.io import atomic_write_json
    from l2s_mj.scenes import load_scene
    from l2s_mj.sensor.noises import NOISE_FREE

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="washington2")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=1, help="runs per path and kind (alternating order)")
    parser.add_argument("--baseline", required=True, help="commit of the old path (the code without the change measured)")
    parser.add_argument("--out", type=Path, default=Path("eval/results/paper_sizing.json"))
    parser.add_argument("--kinds", nargs="+", metavar="UTILITY.NOISE",
                        help="measure only these job kinds (then no core-hours; default: every kind)")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        raise SystemExit("paper_sizing: --steps and --repeats must be at least 1")
    config = load_config("paper")
    camera = config.settings.camera
    jobs = plan_jobs(config)
    kinds = [(utility, NOISE_FREE) for utility in config.utilities] + [("frontier", noise) for noise in config.noise_levels]
    if args.kinds:
        unknown = sorted(set(args.kinds) - {f"{u}.{n}" for u, n in kinds})
        if unknown:
            parser.error(f"--kinds: {', '.join(unknown)} not among the paper config's kinds "
                         f"({', '.join(f'{u}.{n}' for u, n in kinds)})")
        kinds = [(u, n) for u, n in kinds if f"{u}.{n}" in args.kinds]
    scene_dir = str(Path(load_scene(args.scene).dir).resolve())
    load_before = os.getloadavg()
    runs = {"old": {}, "new": {}}
    with tempfile.TemporaryDirectory(prefix="paper-sizing-") as temp:
        trees = {"old": unpack_baseline(args.baseline, Path(temp) / "old"), "new": ROOT}
        for index, (utility, noise) in enumerate(kinds):
            key = f"{utility}.{noise}"
            settings = {"scene": scene_dir, "utility": utility, "noise": noise, "steps": args.steps,
                        "width": camera.width, "height": camera.height}
            for repeat in range(args.repeats):
                order = ("old", "new") if (index + repeat) % 2 == 0 else ("new", "old")
                for name in order:
                    runs[name].setdefault(key, []).append(run_kind(trees[name], settings))
            print(f"{key}: " + ", ".join(f"{name} {statistics.median(r['cpu_seconds'] for r in runs[name][key]):.1f}"
                                          for name in runs) + f" CPU s per {args.steps}-step episode",
                  file=sys.stderr, flush=True)

    def per_step(rows: list) -> float:
        """The median CPU seconds of a step after step 0 (the episode's step and its replay's share)."""
        return statistics.median(r["step_cpu_seconds"] + r["replay_cpu_seconds"] / (args.steps + 1) for r in rows)

    def per_episode(rows: list) -> float:
        """The config's episode: the median set-up (to step 0's end) and finish, and the median
        per-step cost times its steps."""
        fixed = statistics.median(r["setup_cpu_seconds"] + r["finish_cpu_seconds"] for r in rows)
        return fixed + per_step(rows) * config.settings.steps

    seconds = {name: {key: per_episode(rows) for key, rows in by_kind.items()} for name, by_kind in runs.items()}
    steps = {name: {key: round(per_step(rows), 5) for key, rows in by_kind.items()} for name, by_kind in runs.items()}
    every_kind = len(kinds) == len(config.utilities) + len(config.noise_levels)
    hours = {name: core_hours(seconds[name], config, jobs) for name in runs} if every_kind else None

    def floor(name: str) -> float | None:
        rows = runs[name].get(RANDOM_KIND)
        return statistics.median(r["floor_ms"] for r in rows) if rows else None

    report = {
        "command": "python " + " ".join([Path(__file__).relative_to(ROOT).as_posix(), *(argv or sys.argv[1:])]),
        "config": "paper", "scene_measured": args.scene, "steps_measured": args.steps, "steps": config.settings.steps,
        "repeats": args.repeats, "baseline": args.baseline, "camera": [camera.width, camera.height],
        "cpu_seconds_per_episode": {name: {k: round(v, 3) for k, v in s.items()} for name, s in seconds.items()},
        "cpu_seconds_per_step": steps,
        "per_step_ratio": {key: steps["old"][key] / steps["new"][key] for key in steps["new"] if steps["new"][key] > 0},
        "random_floor_ms": {name: floor(name) for name in runs},
        "runs": runs,
        "same_efficiency": {key: len({r["efficiency"] for r in runs["old"][key] + runs["new"][key]}) == 1
                            for key in runs["new"]},
        "episodes": len(jobs), "core_hours": hours,
        "episodes_per_core_hour": {name: len(jobs) / h for name, h in hours.items()} if hours else None,
        "speedup": hours["old"] / hours["new"] if hours else None,
        "random_floor_ratio": floor("old") / floor("new") if floor("new") else None,
        "cpu": cpu_model(), "cores": os.cpu_count(),
        "load_average_before_after": [list(load_before), list(os.getloadavg())],
        "note": "noise cases scale the frontier noise/clean cost ratio to each utility; Table 1's held-out "
                "datagen is not included",
    }
    print(atomic_write_json(args.out, report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
