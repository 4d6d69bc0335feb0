"""Protocol v2's targets from benchmark results: is every comparison well posed?

    python eval/protocol_check.py [RESULTS.json ...] [--out eval/results/protocol_check.json]

Defaults to the committed ``catalogue`` and ``medium`` results. Prints JSON per results file and
scene: the start policy, starts, starts whose oracle efficiency is 0, the share of starts on
which the oracle's coverage AUC is at least every other utility's (target >= 0.95, with the
exceptions and their plateau fractions), and learned minus the best hand-crafted utility in
per-start normalised efficiency with its 95 % interval (resolved, or the starts it would need).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RESULTS = [ROOT / "eval" / "results" / name / "results.json" for name in ("catalogue", "medium")]
AUC_SHARE_TARGET = 0.95


def check(results: dict) -> dict:
    scenes = {}
    for scene, row in results["oracle_check"].items():
        paired = results["paired"].get(scene, {})
        learned = paired.get("differences", {}).get("learned", {}).get("per_start_normalised")
        scenes[scene] = {
            "starts": row["starts"],
            "oracle_zero_efficiency": row["oracle_zero_efficiency"],
            "oracle_auc_best_share": row["oracle_auc_best_share"],
            "exceptions": row["exceptions"],
            "learned_minus_best_baseline": None if learned is None else {
                "best_baseline": paired["best_baseline"], "mean": learned["mean"], "ci95": learned["ci95"],
                "episodes": learned["episodes"], "resolved": learned["resolved"],
                "starts_needed": learned["starts_needed"]},
        }
    starts = sum(s["starts"] for s in scenes.values())
    beaten = sum(round((1.0 - s["oracle_auc_best_share"]) * s["starts"]) for s in scenes.values())
    return {
        "config": results["config"]["name"], "start_policy": results["config"].get("starts"),
        "git_commit": results.get("git_commit"), "scenes": scenes,
        "all_scenes": {"starts": starts, "oracle_zero_efficiency": sum(s["oracle_zero_efficiency"] for s in scenes.values()),
                       "oracle_auc_best_share": 1.0 - beaten / starts if starts else None,
                       "scenes_meeting_auc_target": sum((s["oracle_auc_best_share"] or 0) >= AUC_SHARE_TARGET
                                                        for s in scenes.values()),
                       "scenes": len(scenes)},
    }


def main(argv=None) -> int:
    from l2s_mj.io import atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="*", type=Path, default=DEFAULT_RESULTS)
    parser.add_argument("--out", type=Path, default=ROOT / "eval" / "results" / "protocol_check.json")
    args = parser.parse_args(argv)
    report = {}
    for path in args.results:
        try:
            report[str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)] = check(json.loads(path.read_text()))
        except (OSError, ValueError, KeyError) as error:
            print(f"protocol_check: {path}: not a benchmark results.json of this version ({error})", file=sys.stderr)
            return 2
    print(atomic_write_json(args.out, report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
