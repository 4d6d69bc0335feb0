"""Which utility rankings a regeneration moved: per run and scene, every pair of utilities whose order
by per-start normalised efficiency flipped between an old and a new results.json, and whether the
flip lies within noise (the two utilities' 95 % intervals overlap in the old run or in the new one).

    python eval/ranking_changes.py --old REV --runs quick medium catalogue ... [--out JSON]

``--old REV`` reads each run's old ``eval/results/NAME/results.json`` from that git revision and the
new one from the working tree. Prints JSON: per run the scenes compared, the pairs, the flips (with
both runs' means and intervals) and how many lie outside noise, and the totals.
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
from pathlib import Path

from l2s_mj.io import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]


def read_results(old_revision: str | None, name: str) -> dict:
    """``eval/results/NAME/results.json`` at ``old_revision`` (git), or in the working tree (None)."""
    relative = f"eval/results/{name}/results.json"
    if old_revision is None:
        return json.loads((ROOT / relative).read_text())
    shown = subprocess.run(["git", "-C", str(ROOT), "show", f"{old_revision}:{relative}"], capture_output=True,
                           text=True)
    if shown.returncode:
        raise SystemExit(f"ranking_changes: {relative} not in {old_revision}")
    return json.loads(shown.stdout)


def per_start(table: dict) -> dict:
    """{utility: (mean, ci95)} of one scene's efficiency cells, for utilities with a per-start value."""
    return {utility: (cell["per_start"]["mean"], cell["per_start"]["ci95"]) for utility, cell in table.items()
            if isinstance(cell, dict) and cell.get("per_start") and cell["per_start"].get("mean") is not None}


def overlap(first: list, second: list) -> bool:
    return first[0] <= second[1] and second[0] <= first[1]


def scene_flips(old: dict, new: dict) -> tuple[int, list[dict]]:
    """The pairs of one scene compared, and those whose order flipped."""
    before, after = per_start(old), per_start(new)
    flips, pairs = [], 0
    for a, b in itertools.combinations(sorted(before.keys() & after.keys()), 2):
        pairs += 1
        if (before[a][0] - before[b][0]) * (after[a][0] - after[b][0]) < 0:
            noise = overlap(before[a][1], before[b][1]) or overlap(after[a][1], after[b][1])
            flips.append({"pair": [a, b], "old_means": [before[a][0], before[b][0]],
                          "new_means": [after[a][0], after[b][0]], "old_ci95": [before[a][1], before[b][1]],
                          "new_ci95": [after[a][1], after[b][1]], "within_noise": noise})
    return pairs, flips


def compare_run(old: dict, new: dict) -> dict:
    scenes = sorted(old["efficiency"].keys() & new["efficiency"].keys())
    rows, pairs = {}, 0
    for scene in scenes:
        compared, flips = scene_flips(old["efficiency"][scene], new["efficiency"][scene])
        pairs += compared
        if flips:
            rows[scene] = flips
    flips = [flip for scene_rows in rows.values() for flip in scene_rows]
    return {"scenes": len(scenes), "pairs": pairs, "flips": len(flips),
            "flips_outside_noise": sum(not flip["within_noise"] for flip in flips), "by_scene": rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", required=True, help="git revision of the old results")
    parser.add_argument("--runs", nargs="+", required=True, help="run names under eval/results/")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    runs = {name: compare_run(read_results(args.old, name), read_results(None, name)) for name in args.runs}
    output = {"benchmark": "ranking_changes", "command": "python eval/ranking_changes.py " + " ".join(
        sys.argv[1:] if argv is None else argv), "old": args.old, "runs": runs,
        "totals": {key: sum(run[key] for run in runs.values()) for key in ("pairs", "flips", "flips_outside_noise")}}
    print(atomic_write_json(args.out, output) if args.out else json.dumps(output, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
