"""Regenerate README.md's results table from a benchmark's results.json, and its step-time table
from ``eval/results/bench_step.json`` (``python eval/bench_step.py`` output).

    python eval/update_readme.py [results/quick/results.json] [--step eval/results/bench_step.json]

Rewrites the blocks between the RESULTS and STEP markers of README.md and prints the tables as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from l2s_mj.benchmark.report import inference_dtype

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- RESULTS:BEGIN -->", "<!-- RESULTS:END -->"
STEP_BEGIN, STEP_END = "<!-- STEP:BEGIN -->", "<!-- STEP:END -->"
PHASES = ("render", "integrate", "score", "select")


def results_table(results: dict) -> tuple[str, dict]:
    config = results["config"]
    episode = config["episode"]
    efficiency, timing = results["efficiency"], results["timing"]
    scenes = list(efficiency)
    lines = [
        f"Config `{config['name']}`: {config['episodes']} episodes x {episode['steps']} steps per scene and utility, "
        f"camera {episode['camera']['width']}x{episode['camera']['height']}, {results['machine']['cores']} cores "
        f"({results['machine'].get('cpu') or 'unknown CPU'}), "
        f"wall time {results['wall_time_s']:.0f} s, commit `{(results['git_commit'] or '')[:10]}`, starts from the "
        f"`{episode['starts']}` policy, learned utility in {inference_dtype(results)}. "
        "Efficiency normalised by the oracle (the paper's ratio of means "
        "over the same starts) with its 95 % bootstrap interval over starts and the starts behind it (n); coverage "
        "AUC (mean of ObsSurf_t / |Surf| over the episode) beside it; time per step in seconds.",
        "",
        "| utility | " + " | ".join(f"{scene} | {scene} AUC" for scene in scenes) + " | s/step |",
        "| --- " * (2 * len(scenes) + 2) + "|",
    ]
    table = {}
    for utility in config["utilities"]:
        cells = []
        for scene in scenes:
            cell = efficiency[scene].get(utility)
            auc = results["coverage"][scene].get(utility, {}).get("auc")
            cells.append("-" if not cell else f"{cell['normalised']:.2f} {_interval(cell['normalised_ci95'])} "
                         f"(n={cell['episodes']})")
            cells.append("-" if not auc else f"{auc['mean']:.3f} {_interval(auc['ci95'], 3)}")
            table.setdefault(utility, {})[scene] = None if not cell else {
                "normalised": cell["normalised"], "ci95": cell["normalised_ci95"], "episodes": cell["episodes"],
                "coverage_auc": None if not auc else auc["mean"]}
        step = timing.get(utility, {}).get("step")
        table[utility]["s_per_step"] = step
        lines.append(f"| {utility} | " + " | ".join(cells) + f" | {'-' if step is None else f'{step:.3f}'} |")
    return "\n".join(lines), table


def _interval(interval, digits=2) -> str:
    return "[-]" if not interval else f"[{interval[0]:.{digits}f}, {interval[1]:.{digits}f}]"


def step_table(bench: dict) -> tuple[str, dict]:
    settings = bench["settings"]
    lines = [
        f"Whole exploration step (`python eval/bench_step.py`, `{settings['scene']}`, "
        f"{settings['width']}x{settings['height']} depth, {settings['ray_reduction']}, r = {settings['voxel_size_m']} m, "
        f"lazy evaluation {'on' if settings['lazy'] else 'off'}; load average "
        f"{settings['machine']['load_average'][0]:.1f}; seconds):",
        "",
        "| utility | step | " + " | ".join(PHASES) + " | target |",
        "| --- " * (len(PHASES) + 3) + "|",
    ]
    table = {}
    for utility, row in bench["utilities"].items():
        target = row.get("target_s")
        phases = " | ".join(f"{row['phases_s'][phase]:.4f}" for phase in PHASES)
        lines.append(f"| {utility} | {row['step_s']:.3f} | {phases} | {'-' if target is None else target} |")
        table[utility] = row["step_s"]
    episode = bench.get("frontier_episode")
    if episode:
        lines += ["", f"A {episode['steps']}-step frontier episode on `{episode['scene']}` takes {episode['wall_s']:.1f} s "
                  f"(target {episode['target_s']:.0f} s); lazy evaluation scored {episode['lazy']['scored']} of "
                  f"{episode['lazy']['exhaustive']} candidate evaluations."]
        table["frontier_episode_s"] = episode["wall_s"]
    return "\n".join(lines), table


def replace_block(content: str, begin: str, end: str, text: str) -> str:
    if begin not in content or end not in content:
        raise ValueError(f"README.md: markers {begin} / {end} are missing")
    head, rest = content.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{text}\n{end}{tail}"


def main(argv: list[str]) -> int:
    from l2s_mj.io import atomic_write_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="?", type=Path, default=ROOT / "eval" / "results" / "quick" / "results.json")
    parser.add_argument("--step", type=Path, default=ROOT / "eval" / "results" / "bench_step.json")
    args = parser.parse_args(argv)
    readme = ROOT / "README.md"
    try:
        text, table = results_table(json.loads(args.results.read_text()))
        step_text, steps = step_table(json.loads(args.step.read_text()))
        content = replace_block(readme.read_text(), BEGIN, END, text)
        content = replace_block(content, STEP_BEGIN, STEP_END, step_text)
    except (OSError, ValueError, KeyError) as error:
        print(f"update_readme: {error}", file=sys.stderr)
        return 2
    atomic_write_text(readme, content)
    print(json.dumps({"results": table, "step_s": steps}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
