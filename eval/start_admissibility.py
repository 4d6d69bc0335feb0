"""The data behind the informative-start threshold (``l2s_mj.starts.MIN_FIRST_VIEW_SURFACE``).

    python eval/start_admissibility.py [--scenes default,...] [--draws 300] [--oracle-scenes default,...]
                                       [--per-band 2] [--steps 30] [--out eval/results/start_admissibility.json]

For every scene: the first-view surface counts (ground-truth surface voxels that one noise-free
measurement by the criterion camera observes) of the first ``--draws`` collision-free uniform
starts of seed 0 (the paper's sampler), as quantiles and as the share of starts in each band.
Then, on the ``--oracle-scenes``, from ``--per-band`` starts of each band, a short oracle episode (160 x 120, the planner's
plateau tie-break on): its final coverage and the share of its steps spent on plateaus (every
candidate with the same score). Prints JSON and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

BANDS = ((0, 1), (1, 50), (50, 200), (200, 1000), (1000, None))


def band_name(band) -> str:
    low, high = band
    return f">={low}" if high is None else f"{low}-{high - 1}"


def first_view_counts(scene_name: str, draws: int) -> np.ndarray:
    from l2s_mj.scenes import load_scene
    from l2s_mj.starts import FirstView, collision_free_draws

    scene = load_scene(scene_name)
    view = FirstView(scene)
    counts = []
    try:
        for pose in collision_free_draws(scene, 0):
            counts.append(view.surface_voxels(pose))
            if len(counts) == draws:
                break
    finally:
        view.close()
    return np.asarray(counts)


def oracle_episode(scene: str, start_index: int, steps: int) -> dict:
    from l2s_mj.episode import EpisodeConfig, run_episode
    from l2s_mj.geometry import CameraSpec

    trace = run_episode(EpisodeConfig(scene=scene, utility="oracle", steps=steps, seed=0, starts="uniform",
                                      start_index=start_index, camera=CameraSpec(160, 120), rerun_mesh=False))
    return {"start_index": start_index, "final_coverage": float(trace.coverage[-1]),
            "plateau_fraction": len(trace.plateau_steps) / (steps + 1)}


def scene_report(scene: str, draws: int, per_band: int, steps: int) -> dict:
    print(f"{scene}: first views of {draws} draws, oracle runs from {per_band} starts per band", file=sys.stderr,
          flush=True)
    counts = first_view_counts(scene, draws)
    bands = {}
    for band in BANDS:
        low, high = band
        inside = np.flatnonzero((counts >= low) & (counts < (high if high is not None else np.inf)))
        runs = [oracle_episode(scene, int(index), steps) for index in inside[:per_band]]
        bands[band_name(band)] = {
            "share": float(len(inside) / len(counts)),
            "oracle_runs": runs,
            "mean_final_coverage": float(np.mean([r["final_coverage"] for r in runs])) if runs else None,
            "mean_plateau_fraction": float(np.mean([r["plateau_fraction"] for r in runs])) if runs else None,
        }
    return {"draws": len(counts), "quantiles": dict(zip(("p10", "p25", "p50", "p75", "p90"),
                                                        np.percentile(counts, [10, 25, 50, 75, 90]).tolist())),
            "bands": bands}


def main(argv=None) -> int:
    from l2s_mj.io import atomic_write_json
    from l2s_mj.scenes import SCENE_NAMES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default=",".join(SCENE_NAMES))
    parser.add_argument("--draws", type=int, default=300)
    parser.add_argument("--oracle-scenes", default="default,washington1,osm_munich,osm_sanfrancisco")
    parser.add_argument("--per-band", type=int, default=2)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--out", type=Path, default=Path("eval/results/start_admissibility.json"))
    args = parser.parse_args(argv)
    report = {"draws_per_scene": args.draws, "oracle_steps": args.steps,
              "scenes": {scene: scene_report(scene, args.draws,
                                             args.per_band if scene in args.oracle_scenes.split(",") else 0, args.steps)
                         for scene in args.scenes.split(",")}}
    print(atomic_write_json(args.out, report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
