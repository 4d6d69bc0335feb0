"""The learned utility's time per step in full benchmark episodes, float32 vs bfloat16; JSON.

    python eval/learned_step.py [--config quick] [--starts 3] [--results RESULTS_JSON...]

Runs the noise-free learned episodes of ``--config`` (its scenes, first ``--starts`` starts, steps,
camera; no rerun log; one thread, as in a bench worker) once per precision, the two precisions alternating episode by episode so
that both see the same machine load, and reports Table 3's phases per precision (mean seconds per
step) with the score phase split into the multi-scale input extraction and the ConvNet forward
pass, the poses scored per step and per call, and each episode's efficiency. ``--results`` adds
Table 3's learned row of ``l2s bench`` runs (e.g. ``--config quick --inference-dtype bfloat16``
into a scratch folder, and the committed float32 ``eval/results/quick/results.json``). The target
is issue 16's: a learned step of at most 0.06 s. Timings are the machine's under its load.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

from l2s_mj.executor import WORKER_ENV, cpu_model

os.environ.setdefault("MUJOCO_GL", "egl")
for _name, _value in WORKER_ENV.items():  # one thread per library, as in an l2s bench worker
    os.environ.setdefault(_name, _value)

import numpy as np  # noqa: E402  (after the thread settings)

TARGET_STEP_S = 0.06
PHASES = ("render", "integrate", "score", "select")


class ScoreProfile:
    """Seconds and poses of the learned utility's calls, split into input extraction and forward pass."""

    def __init__(self):
        self.calls = self.poses = 0
        self.extract_s = self.score_s = 0.0

    def install(self):
        """Wrap ``LearnedUtility._score`` and the multi-scale extraction it calls; returns the undo."""
        import l2s_mj.mapping as mapping
        from l2s_mj.utilities.learned import LearnedUtility

        score, extract = LearnedUtility._score, mapping.multiscale_input

        def timed_extract(*args, **kwargs):
            started = time.perf_counter()
            try:
                return extract(*args, **kwargs)
            finally:
                self.extract_s += time.perf_counter() - started

        def timed_score(utility, voxel_map, poses):
            started = time.perf_counter()
            try:
                return score(utility, voxel_map, poses)
            finally:
                self.score_s += time.perf_counter() - started
                self.calls += 1
                self.poses += len(poses)

        mapping.multiscale_input, LearnedUtility._score = timed_extract, timed_score

        def undo():
            mapping.multiscale_input, LearnedUtility._score = extract, score
        return undo


def run_learned(config, scene: str, start: int, dtype: str) -> dict:
    """One noise-free learned episode of the bench config in ``dtype``: phases, score split, efficiency."""
    from l2s_mj.episode import run_episode

    profile = ScoreProfile()
    undo = profile.install()
    try:
        episode = config.episode_config(scene, "learned", start)
        trace = run_episode(dataclasses.replace(episode, inference_dtype=dtype))
    finally:
        undo()
    steps = len(trace.poses)
    return {"scene": scene, "start_index": start, "inference_dtype": trace.inference_dtype,
            "efficiency": trace.efficiency,
            "phases_s": {phase: float(np.mean(trace.phase_times[phase])) for phase in PHASES},
            "extract_s": profile.extract_s / steps, "forward_s": (profile.score_s - profile.extract_s) / steps,
            "calls_per_step": profile.calls / steps, "poses_per_call": profile.poses / max(profile.calls, 1)}


def summary(episodes: list[dict], target: float) -> dict:
    phases = {phase: float(np.mean([e["phases_s"][phase] for e in episodes])) for phase in PHASES}
    step = sum(phases.values())
    return {"step_s": step, "meets_target": step <= target, "phases_s": phases,
            **{key: float(np.mean([e[key] for e in episodes]))
               for key in ("extract_s", "forward_s", "calls_per_step", "poses_per_call")},
            "episodes": len(episodes)}


def machine() -> dict:
    """The CPU, its cores and bfloat16 flags, and the load average after the run (other jobs share it)."""
    from l2s_mj.utilities.learned import BFLOAT16_CPU_FLAGS

    text = Path("/proc/cpuinfo").read_text()
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "bfloat16_flags": [f for f in BFLOAT16_CPU_FLAGS if f" {f}" in text],
            "load_average_1_5_15": [round(load, 2) for load in os.getloadavg()]}


def bench_row(path: Path, target: float) -> dict:
    """Table 3's learned row of an ``l2s bench`` results.json, with the precision and machine of its run."""
    from l2s_mj.benchmark.report import inference_dtype

    results = json.loads(path.read_text())
    timing = results["timing"]
    row = timing["learned"]
    return {"inference_dtype": inference_dtype(results), "machine": results["machine"],
            "git_commit": results["git_commit"], "wall_time_s": results["wall_time_s"],
            "step_s": row["step"], "step_ci95_s": row.get("step_ci95"), "meets_target": row["step"] <= target,
            "phases_s": {phase: row[phase] for phase in PHASES}, "episodes": row["episodes"],
            "frontier_step_s": timing.get("frontier", {}).get("step"),
            "oracle_step_s": timing.get("oracle", {}).get("step"),
            "efficiency_normalised": {scene: cells["learned"]["normalised"]
                                      for scene, cells in results["efficiency"].items() if "learned" in cells},
            "spearman": {r["name"]: r["spearman"] for r in results["spearman"]}}


def main(argv=None) -> int:
    import torch

    from l2s_mj.benchmark import load_config
    from l2s_mj.utilities.learned import BFLOAT16, FLOAT32, cpu_supports_bfloat16

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="quick")
    parser.add_argument("--starts", type=int, default=3, help="starts per scene (default 3)")
    parser.add_argument("--results", nargs="*", type=Path, default=[], help="results.json of l2s bench runs")
    parser.add_argument("--target", type=float, default=TARGET_STEP_S)
    args = parser.parse_args(argv)
    config = load_config(args.config)
    dtypes = (FLOAT32, BFLOAT16) if cpu_supports_bfloat16() else (FLOAT32,)
    episodes = defaultdict(list)
    for index, (scene, start) in enumerate((s, i) for s in config.scenes for i in range(args.starts)):
        for dtype in dtypes if index % 2 == 0 else dtypes[::-1]:
            episodes[dtype].append(run_learned(config, scene, start, dtype))
    print(json.dumps({
        "what": "learned utility's time per step in full benchmark episodes, float32 vs bfloat16 (issue 16)",
        "command": " ".join(["python eval/learned_step.py", *sys.argv[1:]]),
        "config": args.config, "starts": args.starts, "target_step_s": args.target,
        "machine": machine(), "torch_threads": torch.get_num_threads(),
        "interleaved": {dtype: summary(runs, args.target) for dtype, runs in episodes.items()},
        "episodes": {dtype: runs for dtype, runs in episodes.items()},
        "bench_runs": {str(path): bench_row(path, args.target) for path in args.results},
    }, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
