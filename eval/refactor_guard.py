"""The numbers a tiny benchmark produces, so that a refactor can show it changed none of them.

Runs every utility, a dropout+sigma noise level and stereo, and Table 1's held-out datagen on the
default scene (2 starts x 4 steps at 80x60), then prints one JSON object: per episode the ObsSurf
curve, a digest of the poses and the collision steps; per table cell the efficiency and coverage
numbers; the Spearman rows. ``tests/test_refactor_guard.py`` reruns it and compares with the
committed ``eval/results/refactor_guard.json``.

Usage: python eval/refactor_guard.py [--write]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from l2s_mj.benchmark import run_benchmark
from l2s_mj.benchmark.config import parse_config
from l2s_mj.utilities import UTILITIES

COMMITTED = Path(__file__).parent / "results" / "refactor_guard.json"
GUARD_CONFIG = {"name": "refactor_guard", "scenes": ["default"], "utilities": list(UTILITIES), "episodes": 2,
                "noise_levels": ["medium", "stereo"], "noise_utilities": ["frontier", "learned"],
                "spearman_episodes": 1, "rerun": False,
                # float32: the same numbers on CPUs with and without bfloat16
                "episode": {"steps": 4, "camera": {"width": 80, "height": 60}, "inference_dtype": "float32"}}
CELL_KEYS = ("efficiency", "coverage", "noise", "paired")


def guard_numbers(workers: int = 2) -> dict:
    """Run the guard benchmark in a temporary folder and return its numbers (no timings, no paths)."""
    with tempfile.TemporaryDirectory(prefix="refactor_guard_") as tmp:
        out = Path(tmp) / "bench"
        results = run_benchmark(parse_config(dict(GUARD_CONFIG)), out, workers=workers, show_progress=False)
        episodes = {}
        for episode in results["episodes"]:
            trace = json.loads((out / _episode_folder(out, episode) / "trace.json").read_text())
            poses = np.asarray(trace["poses"], dtype=np.float64)
            episodes[f"{episode['utility']}/{episode['noise']}/{episode['start_index']}"] = {
                "obs_surf": trace["obs_surf"], "poses_sha256": hashlib.sha256(poses.tobytes()).hexdigest(),
                "collision_steps": trace["collision_steps"], "candidate_counts": trace["candidate_counts"],
                "efficiency": episode["efficiency"]}
        spearman = [{key: row[key] for key in ("name", "spearman", "mse", "loss", "samples")}
                    for row in results["spearman"]]
    return {"config": GUARD_CONFIG, "episodes": dict(sorted(episodes.items())), "spearman": spearman,
            **{key: results[key] for key in CELL_KEYS}}


def _episode_folder(out: Path, episode: dict) -> Path:
    matches = [path.parent for path in out.rglob("result.json") if json.loads(path.read_text())["key"] == episode["key"]]
    if len(matches) != 1:
        raise RuntimeError(f"refactor guard: episode {episode['key']} has {len(matches)} folders")
    return matches[0].relative_to(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"write the numbers to {COMMITTED}")
    args = parser.parse_args(argv)
    numbers = guard_numbers()
    text = json.dumps(numbers, indent=1, sort_keys=True)
    if args.write:
        from l2s_mj.io import atomic_write_text

        atomic_write_text(COMMITTED, text + "\n")
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
