"""Choosing cost_aware's travel lambda on development scenes, never on the evaluation scenes.

Runs the learned utility (and any other ``--utilities``) under greedy/teleport once and under
greedy/cost_aware at every lambda of a grid, from the same manifest starts, through the
benchmark's own episode job (``l2s_mj.benchmark.runner.execute_job``; a rerun resumes by episode
key). Each lambda is compared with teleport by the benchmark's own statistics
(``aggregate.beyond_table`` per scene, ``aggregate.beyond_pooled`` over every (scene, start)
pair: per-start ratios with 95 % BCa intervals and the episodes behind them), and
``choose_lambda`` applies ``SELECTION_RULE`` to the learned utility's per-scene and pooled ratios.

Development scenes (default): washington2 (the learned utility's training city), sanfrancisco,
and two layouts that no benchmark uses, built on first use into ``--scenes-dir`` from the paris
and neighborhood generators with other seeds (``DEV_LAYOUTS``). An evaluation scene
(``l2s_mj.learning.cities.EVALUATION_SCENES``, by name or by generator, seed and size) is refused.

Usage: python eval/travel_lambda_sweep.py [--workers 2] [--out results/travel_lambda_sweep]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from l2s_mj.benchmark.aggregate import beyond_pooled, beyond_table
from l2s_mj.benchmark.config import DEFAULT_VARIANT, BenchConfig, parse_config
from l2s_mj.benchmark.jobs import EpisodeJob
from l2s_mj.benchmark.runner import execute_job, finished_result
from l2s_mj.errors import L2SError
from l2s_mj.executor import Executor, cpu_model
from l2s_mj.io import output_dir
from l2s_mj.utilities.registry import LEARNED, ORACLE

COST_AWARE = "greedy/cost_aware"
TELEPORT_FOLDER = "teleport"
LAMBDAS = (0.0, 0.05, 0.07, 0.1, 0.2, 0.4, 0.8)  # per metre
CATALOGUE_DEV_SCENES = ("washington2", "sanfrancisco")
DEV_LAYOUTS = {"paris_seed13": ("paris", 13), "neighborhood_seed15": ("neighborhood", 15)}  # name: (generator, seed)
DEV_LAYOUT_SIZE_M = 200.0  # the side of the medium cities
TARGET = {"auc_per_100m_ratio": 2.0, "coverage_auc_ratio": 0.85}  # issue 18's target, per city
MIN_POOLED_AUC_RATIO = 0.9  # above the target's 0.85: a margin for scenes the choice has not seen
SELECTION_RULE = ("the lambda with the largest pooled (every dev scene and start) mean per-start AUC-per-100m "
                  f"ratio vs teleport among those whose mean coverage-AUC ratio is >= {TARGET['coverage_auc_ratio']} "
                  f"on every dev scene and >= {MIN_POOLED_AUC_RATIO} pooled; ties go to the smaller lambda; "
                  "none qualifying: None")
RATIOS = ("coverage_auc_ratio", "auc_per_100m_ratio")


def _complete(means: dict[float, dict]) -> dict[float, dict]:
    """The lambdas whose pooled and per-scene means are all measured (a path of 0 m has no per-100m ratio)."""
    return {lam: value for lam, value in means.items()
            if all(cell[key] is not None for cell in (value["pooled"], *value["scenes"].values()) for key in RATIOS)}


def choose_lambda(means: dict[float, dict]) -> float | None:
    """``SELECTION_RULE`` over ``{lambda: {"pooled": cell, "scenes": {scene: cell}}}``, each cell the mean
    ``coverage_auc_ratio`` and ``auc_per_100m_ratio``."""
    eligible = [(value["pooled"]["auc_per_100m_ratio"], -lam, lam) for lam, value in _complete(means).items()
                if value["pooled"]["coverage_auc_ratio"] >= MIN_POOLED_AUC_RATIO
                and all(cell["coverage_auc_ratio"] >= TARGET["coverage_auc_ratio"] for cell in value["scenes"].values())]
    return max(eligible)[2] if eligible else None


def meets_target(means: dict[float, dict]) -> list[float]:
    """The lambdas whose means meet issue 18's ``TARGET`` on every dev scene."""
    return sorted(lam for lam, value in _complete(means).items()
                  if all(cell[key] >= bound for cell in value["scenes"].values() for key, bound in TARGET.items()))


def pareto_front(means: dict[float, dict]) -> list[float]:
    """The lambdas no other lambda beats in both pooled coverage-AUC ratio and AUC-per-100m ratio."""
    points = {lam: tuple(value["pooled"][key] for key in RATIOS) for lam, value in _complete(means).items()}
    return sorted(lam for lam, (auc, per_100m) in points.items()
                  if not any(a >= auc and q >= per_100m and (a, q) != (auc, per_100m) for a, q in points.values()))


def dev_scenes(scenes_dir: Path) -> list[str]:
    """The development scenes: the catalogue ones and ``DEV_LAYOUTS`` (built and given starts when missing)."""
    from l2s_mj.learning.cities import build_city
    from l2s_mj.scenes import load_scene
    from l2s_mj.starts import scene_manifest

    scenes = list(CATALOGUE_DEV_SCENES)
    for name, (generator, seed) in DEV_LAYOUTS.items():
        path = build_city({"name": name, "style": generator, "seed": seed}, DEV_LAYOUT_SIZE_M, scenes_dir)
        scene_manifest(load_scene(str(path)))
        scenes.append(str(path))
    return scenes


def check_development_scene(scene: str) -> None:
    """Refuse an evaluation scene (by name, or by its generator, seed and size) as a dev scene."""
    from l2s_mj.learning.cities import EVALUATION_SCENES, check_training_scene
    from l2s_mj.learning.datagen import scene_identity
    from l2s_mj.scenes import load_scene

    if Path(scene).name in EVALUATION_SCENES:  # before loading: an evaluation scene is never built for this
        raise L2SError(f"travel lambda sweep: {scene!r} is an evaluation scene; choose lambda on development scenes")
    check_training_scene(scene_identity(load_scene(scene)), "travel lambda sweep: development scenes")


def sweep_config(scenes, utilities, lam: float, args) -> BenchConfig:
    """The benchmark config of one lambda's episodes (a config always lists the oracle; only ``utilities`` run)."""
    return parse_config({"name": "travel_lambda_sweep", "scenes": list(scenes),
                         "utilities": list(dict.fromkeys([ORACLE, *utilities])), "variant_utilities": list(utilities),
                         "episodes": args.episodes, "variants": [COST_AWARE], "rerun": False,
                         "episode": {"steps": args.steps, "camera": {"width": args.width, "height": args.height},
                                     "seed": args.seed, "travel_lambda": float(lam),
                                     "inference_dtype": "float32"}})  # the committed sweep's precision, on any CPU


def run_sweep(scenes, utilities, lambdas, args) -> dict:
    """Every teleport episode once and every cost_aware episode per lambda (each in its own folder)."""
    folders = [TELEPORT_FOLDER, *(lambda_folder(lam) for lam in lambdas)]
    with output_dir(Path(args.out), "travel-lambda-sweep", folders=folders) as claim:
        for name in folders:
            claim.own_folder(name)
        return _run_sweep(scenes, utilities, lambdas, args)


def lambda_folder(lam: float) -> str:
    return f"lambda_{lam:g}"


def _run_sweep(scenes, utilities, lambdas, args) -> dict:
    out = Path(args.out)
    tasks, results = [], {}
    for lam in (None, *lambdas):  # None: the teleport runs (their key does not hold lambda)
        config = sweep_config(scenes, utilities, 0.0 if lam is None else lam, args)
        folder = out / (TELEPORT_FOLDER if lam is None else lambda_folder(lam))
        variant = DEFAULT_VARIANT if lam is None else COST_AWARE
        for scene in scenes:
            for start in range(args.episodes):
                for utility in utilities:
                    job = EpisodeJob(scene, utility, start, variant=variant)
                    done = finished_result(job, config, folder)
                    if done is None:
                        tasks.append((lam, job, config, str(folder)))
                    else:
                        results[(lam, job)] = done
    by_key = {job.key(config): (lam, job) for lam, job, config, _ in tasks}
    started = time.perf_counter()
    with Executor(execute_job, args.workers, label="travel lambda sweep") as executor:
        for result in executor.results((job, config, folder) for _, job, config, folder in tasks):
            results[by_key[result["key"]]] = result
    failed = [result for result in results.values() if "failed" in result]
    if failed:
        raise L2SError(f"travel lambda sweep: {len(failed)} episodes failed (first: {failed[0]['failed']})")
    return {"results": results, "episodes_run": len(tasks), "wall_s": time.perf_counter() - started,
            "episode_seconds": sum(result["wall_seconds"] for result in results.values())}


def _ratio_cells(against: dict) -> dict:
    return {key: against[key] for key in ("coverage_auc_ratio", "auc_per_100m_ratio", "coverage_auc_difference")}


def summarise(results: dict, scenes, utilities, lambdas, steps: int) -> dict:
    """Per lambda: per scene and pooled, each utility's ratios vs teleport and path metres per step."""
    teleport = [result for (lam, _), result in results.items() if lam is None]
    per_lambda = {}
    for lam in lambdas:
        runs = teleport + [result for (key, _), result in results.items() if key == lam]
        table, pooled = beyond_table(runs), beyond_pooled(runs)
        per_scene = {}
        for scene in scenes:
            name = Path(scene).name
            per_scene[name] = {}
            for utility in utilities:
                cells = table[scene][utility]
                per_scene[name][utility] = {
                    **_ratio_cells(cells[COST_AWARE]["vs_teleport"]),
                    "path_m_per_step": cells[COST_AWARE]["path_m"]["mean"] / steps,
                    "teleport_path_m_per_step": cells[DEFAULT_VARIANT]["path_m"]["mean"] / steps,
                    "coverage_auc": cells[COST_AWARE]["coverage_auc"],
                    "teleport_coverage_auc": cells[DEFAULT_VARIANT]["coverage_auc"]}
        per_lambda[f"{lam:g}"] = {
            "per_scene": per_scene,
            "pooled": {utility: {**_ratio_cells(pooled[utility][COST_AWARE]), "path_m_per_step": float(np.mean(
                [per_scene[Path(s).name][utility]["path_m_per_step"] for s in scenes]))} for utility in utilities}}
    return per_lambda


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--utilities", nargs="+", default=[LEARNED], help="utilities to run (learned is selected on)")
    parser.add_argument("--lambdas", nargs="+", type=float, default=list(LAMBDAS), help="lambda grid (per metre)")
    parser.add_argument("--episodes", type=int, default=4, help="manifest starts per scene")
    parser.add_argument("--steps", type=int, default=80)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scenes", nargs="+", help="development scenes (default: the catalogue ones and DEV_LAYOUTS)")
    parser.add_argument("--scenes-dir", default="results/dev_scenes", help="where DEV_LAYOUTS are built")
    parser.add_argument("--out", default="results/travel_lambda_sweep", help="episode folders (resumable)")
    args = parser.parse_args(argv)
    if LEARNED not in args.utilities:
        raise L2SError("travel lambda sweep: --utilities must include learned (the lambda is chosen on it)")
    if any(not (np.isfinite(lam) and lam >= 0) for lam in args.lambdas) or len(set(args.lambdas)) != len(args.lambdas):
        raise L2SError(f"travel lambda sweep: --lambdas must be distinct numbers >= 0, got {args.lambdas}")
    scenes = args.scenes or dev_scenes(Path(args.scenes_dir))
    for scene in scenes:
        check_development_scene(scene)
    run = run_sweep(scenes, args.utilities, args.lambdas, args)
    per_lambda = summarise(run["results"], scenes, args.utilities, args.lambdas, args.steps)
    means = {lam: {"pooled": {key: per_lambda[f"{lam:g}"]["pooled"][LEARNED][key]["mean"] for key in RATIOS},
                   "scenes": {scene: {key: cells[LEARNED][key]["mean"] for key in RATIOS}
                              for scene, cells in per_lambda[f"{lam:g}"]["per_scene"].items()}} for lam in args.lambdas}
    output = {
        "command": "python " + " ".join(["eval/travel_lambda_sweep.py", *(argv if argv is not None else sys.argv[1:])]),
        "settings": {"scenes": [Path(s).name for s in scenes], "dev_layouts": DEV_LAYOUTS, "utilities": args.utilities,
                     "lambdas": args.lambdas, "episodes": args.episodes, "steps": args.steps,
                     "width": args.width, "height": args.height, "seed": args.seed, "starts": "manifest"},
        "selection_rule": SELECTION_RULE,
        "target": TARGET,
        "lambdas": per_lambda,
        "learned_means": {f"{lam:g}": value for lam, value in means.items()},
        "pareto_front": [f"{lam:g}" for lam in pareto_front(means)],
        "lambdas_meeting_target_on_every_dev_scene": [f"{lam:g}" for lam in meets_target(means)],
        "chosen_lambda": choose_lambda(means),
        "episodes_run": run["episodes_run"],
        "wall_s": round(run["wall_s"], 1),
        "episode_seconds_summed": round(run["episode_seconds"], 1),  # every episode's own time, resumed ones too
        "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "workers": args.workers},
    }
    sys.stdout.write(json.dumps(output, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except L2SError as error:
        sys.stderr.write(f"error: {error}\n")
        raise SystemExit(2) from None
