"""Which episodes two benchmark runs of one config share: the same ObsSurf curve and path, or not.

    python eval/compare_runs.py A/results.json B/results.json [--out JSON]

Episodes are matched by scene, utility, planner/motion variant, noise and start index (not by key,
which also holds settings such as the precision). Prints JSON: per utility and variant, how many
matched episodes are equal (ObsSurf per step and travel per move) and how many differ.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def episodes(results: dict) -> dict:
    return {(e["scene"], e["utility"], e.get("variant", "greedy/teleport"), e["noise"], e["start_index"]): e
            for e in results["episodes"]}


def compare(first: dict, second: dict) -> dict:
    a, b = episodes(first), episodes(second)
    table = {}
    for match in sorted(a.keys() & b.keys()):
        _, utility, variant, _, _ = match
        same = all(a[match].get(field) == b[match].get(field) for field in ("obs_surf", "travel_m"))
        cell = table.setdefault(utility, {}).setdefault(variant, {"equal": 0, "different": 0})
        cell["equal" if same else "different"] += 1
    return {"matched": len(a.keys() & b.keys()), "only_first": len(a.keys() - b.keys()),
            "only_second": len(b.keys() - a.keys()), "by_utility": table}


def main(argv=None) -> int:
    from l2s_mj.io import atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", type=Path)
    parser.add_argument("second", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    try:
        report = compare(json.loads(args.first.read_text()), json.loads(args.second.read_text()))
    except (OSError, ValueError, KeyError) as error:
        print(f"compare_runs: {args.first} / {args.second}: not benchmark results.json files ({error})", file=sys.stderr)
        return 2
    report = {"command": "python eval/compare_runs.py " + " ".join(argv if argv is not None else sys.argv[1:])} | report
    if args.out:
        print(atomic_write_json(args.out, report))
    else:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
