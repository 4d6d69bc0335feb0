"""Does a lookahead oracle close the starts where the greedy oracle is not the upper bound?

    python eval/oracle_bound_lookahead.py [--results eval/results/catalogue/results.json]
                                          [--depths 2 3] [--out eval/results/oracle_bound_lookahead.json]

Protocol v2 asks that the oracle's coverage AUC be at least every other utility's on >= 95 % of
starts. The benchmark's oracle check lists the exceptions (``oracle_check`` in a results.json).
For each exception start this script reruns the oracle with the beam-search lookahead planner
(``l2s_mj.planning.lookahead``, beam and budget at their defaults) at each ``--depths`` value, on
the same manifest start, camera and steps as the benchmark, and prints its coverage AUC beside the
greedy oracle's and the best other utility's: whether looking further ahead makes the oracle the
bound there. Coverage is ObsSurf_t / |Surf| (``l2s_mj.benchmark.aggregate.coverage``), AUC its mean
over the episode.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def exception_starts(results: dict) -> list[dict]:
    """One row per (scene, start) where some utility's AUC beat the greedy oracle's."""
    rows = {}
    for scene, check in results["oracle_check"].items():
        for exception in check["exceptions"]:
            row = rows.setdefault((scene, exception["start_index"]), {
                "scene": scene, "start_index": exception["start_index"], "greedy_oracle_auc": exception["oracle_auc"],
                "best_other_auc": 0.0, "best_other": None})
            if exception["auc"] > row["best_other_auc"]:
                row["best_other_auc"], row["best_other"] = exception["auc"], exception["utility"]
    return [rows[key] for key in sorted(rows)]


def lookahead_oracle_auc(config: dict, scene: str, start_index: int, depth: int) -> tuple[float, float]:
    """Coverage AUC of the lookahead oracle on one benchmark start, and the episode's wall seconds."""
    from l2s_mj.benchmark.aggregate import coverage
    from l2s_mj.episode import EpisodeConfig, run_episode

    settings = dict(config["episode"], lookahead_depth=depth)
    episode = EpisodeConfig(**settings, scene=scene, utility="oracle", start_index=start_index, planner="lookahead")
    began = time.perf_counter()
    trace = run_episode(episode)
    seconds = time.perf_counter() - began
    curve = coverage({"obs_surf": trace.obs_surf, "surface_voxels": trace.surface_voxels})
    return float(curve.mean()), seconds


def main(argv=None) -> int:
    from l2s_mj.io import atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=ROOT / "eval" / "results" / "catalogue" / "results.json")
    parser.add_argument("--depths", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--out", type=Path, default=ROOT / "eval" / "results" / "oracle_bound_lookahead.json")
    args = parser.parse_args(argv)
    try:
        results = json.loads(args.results.read_text())
        config = results["config"]
        rows = exception_starts(results)
    except (OSError, ValueError, KeyError) as error:
        print(f"oracle_bound_lookahead: {args.results}: not a benchmark results.json of this version ({error})",
              file=sys.stderr)
        return 2
    for row in rows:
        row["lookahead"] = {}
        for depth in args.depths:
            auc, seconds = lookahead_oracle_auc(config, row["scene"], row["start_index"], depth)
            row["lookahead"][str(depth)] = {"auc": auc, "bound": auc >= row["best_other_auc"],
                                            "gain_over_greedy": auc - row["greedy_oracle_auc"],
                                            "wall_seconds": round(seconds, 1)}
    closed = {str(d): sum(row["lookahead"][str(d)]["bound"] for row in rows) for d in args.depths}
    starts = sum(check["starts"] for check in results["oracle_check"].values())
    report = {
        "command": "python eval/oracle_bound_lookahead.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "results": str(args.results.relative_to(ROOT) if args.results.is_relative_to(ROOT) else args.results),
        "starts": starts, "exception_starts": len(rows), "exceptions": rows,
        "greedy_oracle_bound_share": (starts - len(rows)) / starts,
        "exceptions_closed_by_depth": closed,
    }
    print(atomic_write_json(args.out, report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
