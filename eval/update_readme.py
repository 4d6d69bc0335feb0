"""Regenerate README.md's results table from a benchmark's results.json.

    python eval/update_readme.py [results/quick/results.json]

Rewrites the block between the RESULTS markers of README.md and prints the table as JSON.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- RESULTS:BEGIN -->", "<!-- RESULTS:END -->"


def results_table(results: dict) -> tuple[str, dict]:
    config = results["config"]
    efficiency, timing = results["efficiency"], results["timing"]
    scenes = list(efficiency)
    lines = [
        f"Config `{config['name']}`: {config['episodes']} episodes x {config['steps']} steps per scene and utility, "
        f"camera {config['width']}x{config['height']}, {results['machine']['cores']} cores, "
        f"wall time {results['wall_time_s']:.0f} s, commit `{(results['git_commit'] or '')[:10]}`. "
        "Efficiency normalised by the oracle (mean ± std over episodes); time per step in seconds.",
        "",
        "| utility | " + " | ".join(scenes) + " | s/step |",
        "| --- " * (len(scenes) + 2) + "|",
    ]
    table = {}
    for utility in config["utilities"]:
        cells = []
        for scene in scenes:
            cell = efficiency[scene].get(utility)
            cells.append("-" if not cell else f"{cell['normalised']:.2f} ± {cell['normalised_std']:.2f}")
            table.setdefault(utility, {})[scene] = None if not cell else cell["normalised"]
        step = timing.get(utility, {}).get("step")
        table[utility]["s_per_step"] = step
        lines.append(f"| {utility} | " + " | ".join(cells) + f" | {'-' if step is None else f'{step:.3f}'} |")
    return "\n".join(lines), table


def main(argv: list[str]) -> int:
    path = Path(argv[0]) if argv else ROOT / "eval" / "results" / "quick" / "results.json"
    results = json.loads(path.read_text())
    text, table = results_table(results)
    readme = ROOT / "README.md"
    content = readme.read_text()
    if BEGIN not in content or END not in content:
        print(f"README.md: markers {BEGIN} / {END} are missing", file=sys.stderr)
        return 2
    head, rest = content.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")
    print(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
