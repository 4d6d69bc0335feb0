"""Runs a benchmark's episodes (process pool or Ray) and its held-out datagen, resumable from disk."""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from l2s_mj.benchmark.config import BenchConfig
from l2s_mj.benchmark.jobs import EpisodeJob, plan_jobs, utility_provenance
from l2s_mj.errors import L2SError
from l2s_mj.io import atomic_write_text

RESULT_FILE = "result.json"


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
    from l2s_mj.episode import EpisodeConfig, replay_efficiency, run_episode
    from l2s_mj.geometry import CameraSpec

    folder = job.folder(Path(out_dir))
    folder.mkdir(parents=True, exist_ok=True)
    episode_config = EpisodeConfig(
        scene=job.scene,
        utility=job.utility,
        steps=config.steps,
        seed=config.seed,
        noise=job.noise,
        camera=CameraSpec(config.width, config.height, config.hfov_deg),
        lazy=config.lazy,
        checkpoint=config.checkpoint,
        start_index=job.start_index,
        rerun_path=str(folder / "run.rrd") if config.rerun else None,
    )
    identity = {"key": job.key(config), "scene": job.scene, "utility": job.utility, "noise": job.noise,
                "start_index": job.start_index, "utility_provenance": utility_provenance(job.utility)}
    try:
        trace = run_episode(episode_config)
    except L2SError as error:  # a failed episode is recorded (not stored for resume); the others go on
        return identity | {"failed": str(error)}
    atomic_write_text(folder / "trace.json", trace.to_json())
    result = identity | {
        "efficiency": float(trace.efficiency),
        "obs_surf": [float(v) for v in trace.obs_surf],
        "phase_times": {phase: float(sum(times) / max(len(times), 1)) for phase, times in trace.phase_times.items()},
        "collisions": int(trace.collisions),
        "lazy_savings": int(trace.lazy_savings),
    }
    if job.noise != "none":
        result["replay_efficiency"] = float(replay_efficiency(trace))
    atomic_write_text(folder / RESULT_FILE, json.dumps(result))
    return result


def _check_writable(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as error:
        raise L2SError(f"output folder {out_dir}: not writable ({error.strerror})") from None


def _check_compatible(config: BenchConfig, out_dir: Path) -> None:
    """A results folder belongs to one config name; reusing it for another is an error."""
    path = out_dir / "results.json"
    if not path.exists():
        return
    try:
        previous = json.loads(path.read_text()).get("config", {})
    except ValueError:
        raise L2SError(f"results folder {out_dir}: results.json is corrupt; remove it or choose another --out") from None
    if previous.get("name") != config.name:
        raise L2SError(
            f"results folder {out_dir}: holds results of config {previous.get('name')!r}, not {config.name!r}; "
            "choose another --out"
        )


def _run_pool(jobs, config, out_dir, workers, progress):
    if workers <= 1:
        for job in jobs:
            yield execute_job(job, config, str(out_dir))
            progress.update()
        return
    # spawn, not fork: a forked child of a process that has used torch's OpenMP pool can deadlock
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(execute_job, job, config, str(out_dir)) for job in jobs]
        for future in as_completed(futures):
            yield future.result()
            progress.update()


def _run_ray(jobs, config, out_dir, address, progress):
    """Episodes as Ray tasks; a Ray session started here is shut down at the end."""
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        env = {"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}}
        try:
            if address == "local":
                ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False, runtime_env=env)
            else:
                ray.init(address=address, log_to_driver=False, runtime_env=env)
        except (ConnectionError, RuntimeError, ValueError) as error:
            raise L2SError(f"bench: cannot connect to Ray at {address!r} ({error})") from None
    try:
        remote = ray.remote(execute_job)
        pending = [remote.remote(job, config, str(out_dir)) for job in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
            progress.update()
    finally:
        if started_here:
            ray.shutdown()


def run_benchmark(
    config: BenchConfig, out_dir, workers: int = 1, ray_address: str | None = None, show_progress: bool = True
) -> dict:
    """Run every job of ``config`` not already finished in ``out_dir``; write and return the results."""
    from tqdm import tqdm

    from l2s_mj.benchmark.heldout import generate_heldout
    from l2s_mj.benchmark.report import write_outputs

    out_dir = Path(out_dir)
    _check_writable(out_dir)
    _check_compatible(config, out_dir)
    jobs = plan_jobs(config)
    results = {job: finished_result(job, config, out_dir) for job in jobs}
    todo = [job for job, result in results.items() if result is None]
    started = time.perf_counter()
    progress = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="episodes", unit="ep",
                    disable=not show_progress, file=sys.stderr)
    runner = _run_ray(todo, config, out_dir, ray_address, progress) if ray_address else \
        _run_pool(todo, config, out_dir, workers, progress)
    fresh = list(runner)
    progress.close()
    for result in fresh:
        job = EpisodeJob(result["scene"], result["utility"], result["start_index"], result["noise"])
        results[job] = result
    heldout = generate_heldout(config, out_dir, workers=workers, ray_address=ray_address, progress=show_progress)
    wall_time = time.perf_counter() - started
    return write_outputs(config, out_dir, list(results.values()), wall_time=wall_time, episodes_run=len(todo),
                         heldout=heldout)
