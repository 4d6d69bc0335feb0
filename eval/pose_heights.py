"""Median camera height of the chosen poses, per episode, from a benchmark's traces.

    python eval/pose_heights.py results/medium [--utilities oracle,learned]

Prints JSON {scene: {utility: [median z (m) of each episode, by start index]}}: where a utility
keeps the camera (the learned utility's altitude drift in ``eval/results/README.md``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def pose_heights(results_dir: Path, utilities: list[str] | None = None) -> dict:
    heights: dict = {}
    for trace_path in sorted(Path(results_dir).glob("episodes/*/*/*/trace.json")):
        start, utility, scene = trace_path.parent.name, trace_path.parent.parent.name, trace_path.parents[2].name
        if utilities and utility not in utilities:
            continue
        poses = np.asarray(json.loads(trace_path.read_text())["poses"], dtype=float).reshape(-1, 6)
        heights.setdefault(scene, {}).setdefault(utility, []).append((int(start), round(float(np.median(poses[:, 2])), 2)))
    return {scene: {utility: [z for _, z in sorted(rows)] for utility, rows in sorted(by_utility.items())}
            for scene, by_utility in sorted(heights.items())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", help="a benchmark output folder (holds episodes/)")
    parser.add_argument("--utilities", default="", help="comma-separated utilities (default: all)")
    args = parser.parse_args(argv)
    if not (Path(args.results) / "episodes").is_dir():
        print(f"pose_heights: {args.results}: no episodes/ folder (not a benchmark output)", file=sys.stderr)
        return 2
    print(json.dumps(pose_heights(Path(args.results), [u for u in args.utilities.split(",") if u]), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
