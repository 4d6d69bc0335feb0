"""The learned utility's time per step in full benchmark episodes, per inference dtype; JSON.

    python eval/learned_step.py RESULTS_JSON... [--target 0.06]

Reads the ``results.json`` of ``l2s bench`` runs (e.g. ``quick`` in float32, the committed one, and
``l2s bench --config quick --inference-dtype bfloat16`` into a scratch folder) and prints, per run,
the precision the learned utility ran in, Table 3's learned row (mean step and its phases, seconds),
the learned efficiency normalised by the oracle per scene, Table 1's rho, and whether the step meets
the target (issue 16: 0.06 s). The machine and its load are each run's own: compare runs made on
the same machine.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from l2s_mj.benchmark.report import inference_dtype
from l2s_mj.utilities.registry import LEARNED

TARGET_STEP_S = 0.06


def learned_step(results: dict, target: float) -> dict:
    """One run's learned-utility timing, efficiency and rho."""
    timing = results["timing"][LEARNED]
    return {
        "inference_dtype": inference_dtype(results),
        "config": results["config"]["name"],
        "machine": results["machine"],
        "git_commit": results["git_commit"],
        "wall_time_s": results["wall_time_s"],
        "episodes": timing["episodes"],
        "step_s": timing["step"],
        "step_ci95_s": timing.get("step_ci95"),
        "phases_s": {phase: timing[phase] for phase in ("render", "integrate", "score", "select")},
        "meets_target": timing["step"] <= target,
        "efficiency_normalised": {scene: row[LEARNED]["normalised"] for scene, row in results["efficiency"].items()
                                  if LEARNED in row},
        "spearman": {row["name"]: row["spearman"] for row in results["spearman"]},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path, help="results.json of l2s bench runs")
    parser.add_argument("--target", type=float, default=TARGET_STEP_S, help="target learned step, s (default 0.06)")
    args = parser.parse_args(argv)
    runs = {}
    for path in args.results:
        results = json.loads(path.read_text())
        if LEARNED not in results["timing"]:
            parser.error(f"{path}: no learned episodes")
        runs[str(path)] = learned_step(results, args.target)
    print(json.dumps({"what": "learned utility's time per step in full benchmark episodes (Table 3), per inference "
                      "dtype", "command": " ".join(["python eval/learned_step.py", *sys.argv[1:]]),
                      "target_step_s": args.target, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
