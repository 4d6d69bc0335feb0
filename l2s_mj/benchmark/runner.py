"""Runs a benchmark in stages, resumable from disk: plan, episodes (``l2s_mj.executor``: process pool
or Ray), Table 1 (``heldout``), report (``report``)."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from l2s_mj.benchmark.config import (
    BenchConfig,
    number_settings,
    resolved,
    settings_difference,
    settings_digest,
)
from l2s_mj.benchmark.digests import utility_provenance
from l2s_mj.benchmark.heldout import HELDOUT_DIR, table_1
from l2s_mj.benchmark.jobs import EPISODES_DIR, EpisodeJob, key_inputs, plan_jobs
from l2s_mj.benchmark.report import write_outputs
from l2s_mj.episode import replay_efficiency, run_episode
from l2s_mj.errors import L2SError
from l2s_mj.executor import Executor, probe_ray_address
from l2s_mj.io import atomic_write_text, clean_stale_temps, output_dir
from l2s_mj.scenes import load_scene
from l2s_mj.sensor.noises import NOISE_FREE
from l2s_mj.starts import MANIFEST, scene_manifest

RESULT_FILE = "result.json"
RESULTS_FILE = "results.json"
SETTINGS_FILE = "settings.json"
OUTPUT_FILES = (RESULTS_FILE, SETTINGS_FILE, "report.md", "*.png")  # written at the top of a results folder
EPISODE_FILES = ("trace.json", "run.rrd", RESULT_FILE)
OUTPUT_FOLDERS = (EPISODES_DIR, HELDOUT_DIR)  # the episodes' folders and the held-out datasets: wholly the bench's


def finished_result(job: EpisodeJob, config: BenchConfig, out_dir: Path) -> dict | None:
    """The stored result of a job when it finished under the same settings, else None."""
    path = job.folder(out_dir) / RESULT_FILE
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return result if result.get("key") == job.key(config) else None


def execute_job(job: EpisodeJob, config: BenchConfig, out_dir: str) -> dict:
    """Run one episode (and its ground-truth replay for a noise case); write trace, rerun log, result."""
    folder = job.folder(Path(out_dir))
    folder.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(folder, EPISODE_FILES)
    episode_config = job.episode_config(config, Path(out_dir))
    identity = {"key": job.key(config), "scene": job.scene, "utility": job.utility, "noise": job.noise,
                "variant": job.variant,
                "start_index": job.start_index, "utility_provenance": utility_provenance(job.utility)}
    try:
        trace = run_episode(episode_config)
    except L2SError as error:  # a failed episode is recorded (not stored for resume); the others go on
        return identity | {"failed": str(error)}
    atomic_write_text(folder / "trace.json", trace.to_json())
    result = identity | {
        "efficiency": float(trace.efficiency),
        "obs_surf": [float(v) for v in trace.obs_surf],
        "surface_voxels": int(trace.surface_voxels),
        "start_pose": [float(v) for v in trace.poses[0]],
        "plateau_steps": trace.plateau_steps,
        "phase_times": {phase: float(sum(times) / max(len(times), 1)) for phase, times in trace.phase_times.items()},
        "collisions": int(trace.collisions),
        "lazy_savings": int(trace.lazy_savings),
        "wall_seconds": float(trace.wall_seconds),
        "wrongly_occupied": trace.wrongly_occupied,
        "travel_m": [None if np.isnan(v) else float(v) for v in trace.travel_m],
        "path_collisions": len(trace.path_collision_steps),
        "unreachable_steps": len(trace.lazy.get("unreachable_steps", [])),
        "fallback_steps": len(trace.lazy.get("fallback_steps", [])),
        "budget_steps": len(trace.lazy.get("budget_steps", [])),
        "inference_dtype": trace.inference_dtype,
    }
    if job.noise != NOISE_FREE:
        result["replay_efficiency"] = float(replay_efficiency(trace))
    atomic_write_text(folder / RESULT_FILE, json.dumps(result))
    return result


def _stored_settings(out_dir: Path) -> tuple[str | None, dict | None]:
    """(config name, number-changing settings) of the results already in ``out_dir`` (None: none)."""
    path = out_dir / SETTINGS_FILE
    if not path.is_file():
        return None, None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        raise L2SError(f"results folder {out_dir}: {SETTINGS_FILE} is corrupt; remove it or choose another --out") from None
    return data.get("config"), data.get("settings")


def _claim_settings(config: BenchConfig, out_dir: Path) -> dict:
    """A results folder belongs to one config name and one value of each number-changing setting."""
    settings = number_settings(config)
    name, stored = _stored_settings(out_dir)
    if name is not None and name != config.name:
        raise L2SError(
            f"results folder {out_dir}: holds results of config {name!r}, not {config.name!r}; "
            "choose another --out"
        )
    differences = settings_difference(stored, settings) if stored is not None else []
    if differences:
        raise L2SError(f"results folder {out_dir}: holds results of other settings "
                       f"({', '.join(differences)}); choose another --out")
    atomic_write_text(out_dir / SETTINGS_FILE, json.dumps(
        {"config": config.name, "settings": settings, "digest": settings_digest(settings)}, indent=1) + "\n")
    return settings


def _prepare_starts(config: BenchConfig) -> None:
    """Check (or make, on first use) each scene's start manifest before the job keys hash it."""
    if config.settings.starts != MANIFEST:
        return
    for scene in config.scenes:
        manifest = scene_manifest(load_scene(scene))
        if len(manifest) < config.episodes:
            raise L2SError(f"bench: scene {scene!r}'s start manifest has {len(manifest)} starts, fewer than the "
                           f"config's {config.episodes} episodes (make a longer one with `l2s starts make --count`)")


def run_benchmark(
    config: BenchConfig, out_dir, workers: int = 1, ray_address: str | None = None, show_progress: bool = True,
    force: bool = False, reuse: dict | None = None, added: tuple[str, ...] = (),
) -> dict:
    """Run every job of ``config`` not already finished in ``out_dir``; write and return the results.

    ``out_dir`` must be missing, empty or this config's results folder (``force``: any folder; its
    files are kept); the number-changing settings of its results must be the config's. The stages:
    plan (settings resolved on this machine, start manifests, the jobs and which are finished),
    episodes, Table 1 (held-out datagen and the checkpoint's evaluation), report (rendering only).
    ``reuse`` ({job: result}, from ``reuse.reusable``) gives stored results of jobs whose key matches;
    ``added`` names the utilities scored against each other one (``l2s bench --add``).
    """
    out_dir = Path(out_dir)
    config = resolved(config)
    probe_ray_address(ray_address, "bench")
    with output_dir(out_dir, "bench", force=force, files=OUTPUT_FILES, folders=OUTPUT_FOLDERS) as claim:
        _claim_settings(config, out_dir)
        for name in OUTPUT_FOLDERS:
            claim.own_folder(name)
        plan = plan_run(config, out_dir, reuse or {})
        started = time.perf_counter()
        results = run_episodes(config, plan, out_dir, workers, ray_address, show_progress)
        spearman = table_1(config, out_dir, workers=workers, ray_address=ray_address, progress=show_progress)
        return write_outputs(config, out_dir, results, spearman, wall_time=time.perf_counter() - started,
                             episodes_run=len(plan.todo), key_inputs=plan.key_inputs, added=added)


@dataclass(frozen=True)
class Plan:
    """A run's jobs, the stored results of those finished under the same key, and the jobs to run."""

    jobs: list[EpisodeJob]
    finished: dict
    todo: list[EpisodeJob]
    key_inputs: dict  # what the keys hash besides the settings (``jobs.key_inputs``)


def plan_run(config: BenchConfig, out_dir: Path, reuse: dict) -> Plan:
    """Stage 1: the start manifests checked (made on first use), every job, which of them are finished
    (in ``out_dir``, else among the stored results ``reuse`` of ``l2s bench --add``)."""
    _prepare_starts(config)
    jobs = plan_jobs(config)
    finished = {job: result for job in jobs
                if (result := finished_result(job, config, out_dir) or reuse.get(job)) is not None}
    return Plan(jobs, finished, [job for job in jobs if job not in finished], key_inputs(config))


def run_episodes(config: BenchConfig, plan: Plan, out_dir: Path, workers: int, ray_address: str | None,
                 show_progress: bool) -> list[dict]:
    """Stage 2: the episodes still to run, through the executor; every job's result in plan order."""
    progress = tqdm(total=len(plan.jobs), initial=len(plan.finished), desc="episodes", unit="ep",
                    disable=not show_progress, file=sys.stderr)
    results = dict(plan.finished)
    with Executor(execute_job, workers, ray_address, label="bench", config=config, out_dir=str(out_dir)) as executor:
        for result in executor.results((job,) for job in plan.todo):
            job = EpisodeJob(result["scene"], result["utility"], result["start_index"], result["noise"],
                             result["variant"])
            results[job] = result
            progress.update()
    progress.close()
    return [results[job] for job in plan.jobs]
