"""Benchmark outputs: results.json (every number), report.md (the paper's tables), PNG plots, a summary."""

from __future__ import annotations

import json
import os
import platform
import subprocess
from pathlib import Path

from l2s_mj.benchmark import aggregate
from l2s_mj.benchmark.config import BenchConfig
from l2s_mj.io import atomic_write_bytes, atomic_write_text

PAPER_NORMALISED = {"frontier": "0.09-0.57", "average_entropy": "0.26-0.50", "proximity_count": "0.23-0.60",
                    "learned": "0.74-0.91"}
PAPER_STEP_SECONDS = {"frontier": 0.61, "proximity_count": 5.89, "average_entropy": 8.35, "learned": 0.57}


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None


def _environment() -> dict:
    import mujoco
    import numpy
    import torch

    import l2s_mj

    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {
        "versions": {"l2s_mj": l2s_mj.__version__, "python": platform.python_version(), "mujoco": mujoco.__version__,
                     "numpy": numpy.__version__, "torch": torch.__version__},
        "machine": {"platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count(),
                    "mujoco_gl": os.environ.get("MUJOCO_GL")},
        "git_commit": _git_commit(),
    }


def _spearman(config: BenchConfig) -> list[dict]:
    if not config.spearman_data:
        return []
    from l2s_mj.learning.evaluate import evaluate_checkpoint
    from l2s_mj.utilities.learned import DEFAULT_CHECKPOINT

    result = evaluate_checkpoint(config.checkpoint or DEFAULT_CHECKPOINT, list(config.spearman_data))
    return [row for row in result["rows"] if row["samples"]]


def _fmt(value, digits=3):
    return "-" if value is None else f"{value:.{digits}f}"


def render_report(results: dict) -> str:
    config = results["config"]
    lines = [f"# Benchmark `{config['name']}`", "",
             f"{len(config['scenes'])} scenes x {len(config['utilities'])} utilities x {config['episodes']} episodes "
             f"of {config['steps']} steps, camera {config['width']}x{config['height']}, seed {config['seed']}; "
             f"wall time {results['wall_time_s']:.0f} s on {results['machine']['cores']} cores "
             f"({results['machine']['cpu']}), commit {results['git_commit']}.", ""]
    lines += ["## Table 1: Spearman's rho of predicted vs oracle scores", ""]
    if results["spearman"]:
        lines += ["| dataset | samples | rho | loss |", "| --- | --- | --- | --- |"]
        lines += [f"| {row['name']} | {row['samples']} | {_fmt(row['spearman'])} | {_fmt(row['loss'], 4)} |"
                  for row in results["spearman"]]
    else:
        lines += ["Not part of this config (see `l2s eval-model` and `spearman_data`)."]
    efficiency = results["efficiency"]
    utilities = config["utilities"]
    lines += ["", "## Table 2: efficiency (sum over steps of ObsSurf) normalised by the oracle, mean ± std", ""]
    lines += ["| utility | " + " | ".join(efficiency) + " | paper |", "| --- " * (len(efficiency) + 2) + "|"]
    for utility in utilities:
        cells = [f"{_fmt(row[utility]['normalised'], 2)} ± {_fmt(row[utility]['normalised_std'], 2)}"
                 if utility in row else "-" for row in efficiency.values()]
        lines.append(f"| {utility} | " + " | ".join(cells) + f" | {PAPER_NORMALISED.get(utility, '')} |")
    lines += ["", "Raw efficiency (mean ± std):", "",
              "| utility | " + " | ".join(efficiency) + " |", "| --- " * (len(efficiency) + 1) + "|"]
    for utility in utilities:
        cells = [f"{row[utility]['mean']:.0f} ± {row[utility]['std']:.0f}" if utility in row else "-"
                 for row in efficiency.values()]
        lines.append(f"| {utility} | " + " | ".join(cells) + " |")
    lines += ["", "## Table 3: time per step (s), this machine, same run", "",
              "| utility | step | render | integrate | score | select | paper |", "| --- " * 7 + "|"]
    for utility in (u for u in utilities if u in results["timing"]):
        row = results["timing"][utility]
        lines.append(f"| {utility} | {row['step']:.3f} | {row['render']:.3f} | {row['integrate']:.3f} | "
                     f"{row['score']:.3f} | {row['select']:.4f} | {PAPER_STEP_SECONDS.get(utility, '')} |")
    lines += ["", "## Table 4: noisy depth, viewpoints replayed with true depth, efficiency / noise-free", ""]
    if results["noise"]:
        noise_utilities = sorted({u for row in results["noise"].values() for u in row})
        lines += ["| noise | " + " | ".join(noise_utilities) + " | collisions |", "| --- " * (len(noise_utilities) + 2) + "|"]
        for noise, row in results["noise"].items():
            cells = [_fmt(row[u]["ratio_mean"]) if u in row else "-" for u in noise_utilities]
            collisions = sum(cell["collisions"] for cell in row.values())
            lines.append(f"| {noise} | " + " | ".join(cells) + f" | {collisions} |")
        lines += ["", "Paper: 0.99-1.02 for every noise level and stereo."]
    else:
        lines += ["No noise cases in this config."]
    lines += ["", "## Comparison with the paper", ""] + _discussion(results) + [""]
    lines += ["Plots: `obs_surf_<scene>.png` (observed surface vs step, std bands), `efficiency.png`."]
    return "\n".join(lines) + "\n"


def _discussion(results: dict) -> list[str]:
    notes = []
    for scene, row in results["efficiency"].items():
        if "learned" not in row:
            continue
        baselines = {u: c["normalised"] for u, c in row.items() if u not in ("oracle", "learned", "random")}
        if not baselines:
            continue
        best_name, best = max(baselines.items(), key=lambda item: item[1])
        learned = row["learned"]["normalised"]
        verdict = "above" if learned > best else "not above"
        notes.append(f"- {scene}: learned {learned:.2f} of the oracle, {verdict} the best hand-crafted utility "
                     f"({best_name}, {best:.2f}); paper: learned 0.74-0.91, best baseline <= 0.60.")
    return notes or ["- No learned utility in this config."]


def _plots(results: dict, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    written = []
    for scene, curves in results["curves"].items():
        figure, axes = plt.subplots(figsize=(7, 4.5))
        for utility, curve in curves.items():
            mean, std = np.array(curve["mean"]), np.array(curve["std"])
            steps = np.arange(len(mean))
            axes.plot(steps, mean, label=utility, linewidth=2 if utility in ("oracle", "learned") else 1)
            axes.fill_between(steps, mean - std, mean + std, alpha=0.15)
        axes.set(xlabel="step", ylabel="observed surface ObsSurf", title=f"{scene}")
        axes.legend(fontsize=7, ncol=2)
        written.append(_save_figure(figure, out_dir / f"obs_surf_{Path(scene).name}.png"))
    efficiency = results["efficiency"]
    if efficiency:
        utilities = results["config"]["utilities"]
        figure, axes = plt.subplots(figsize=(max(6, len(utilities)), 4.5))
        width = 0.8 / len(efficiency)
        for index, (scene, row) in enumerate(efficiency.items()):
            values = [row.get(u, {}).get("normalised") or 0.0 for u in utilities]
            errors = [row.get(u, {}).get("normalised_std") or 0.0 for u in utilities]
            axes.bar(np.arange(len(utilities)) + index * width, values, width, yerr=errors, label=scene)
        axes.set_xticks(np.arange(len(utilities)) + 0.4 - width / 2, utilities, rotation=35, ha="right", fontsize=8)
        axes.set(ylabel="efficiency / oracle", title="normalised efficiency")
        axes.legend(fontsize=8)
        written.append(_save_figure(figure, out_dir / "efficiency.png"))
    return written


def _save_figure(figure, path: Path) -> str:
    """Write a figure as PNG atomically and close it; returns the file name."""
    import io

    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    figure.tight_layout()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    atomic_write_bytes(path, buffer.getvalue())
    return path.name


def summary_table(results: dict) -> str:
    efficiency = results["efficiency"]
    scenes = list(efficiency)
    rows = ["utility".ljust(28) + "".join(scene[:16].rjust(18) for scene in scenes) + "s/step".rjust(10)]
    for utility in results["config"]["utilities"]:
        cells = "".join(_fmt(efficiency[s].get(utility, {}).get("normalised"), 3).rjust(18) for s in scenes)
        step = results["timing"].get(utility, {}).get("step")
        rows.append(utility.ljust(28) + cells + _fmt(step, 3).rjust(10))
    return "\n".join(rows)


def write_outputs(config: BenchConfig, out_dir: Path, episode_results: list[dict], wall_time: float,
                  episodes_run: int) -> dict:
    results = {
        "config": config.to_dict(),
        **_environment(),
        "wall_time_s": wall_time,
        "episodes_run": episodes_run,
        "episodes_total": len(episode_results),
        "spearman": _spearman(config),
        "efficiency": aggregate.efficiency_table(episode_results),
        "timing": aggregate.timing_table(episode_results),
        "noise": aggregate.noise_table(episode_results),
        "curves": aggregate.obs_surf_curves(episode_results),
        "episodes": sorted(episode_results, key=lambda r: (r["scene"], r["utility"], r["noise"], r["start_index"])),
    }
    results["plots"] = _plots(results, out_dir)
    atomic_write_text(out_dir / "report.md", render_report(results))
    atomic_write_text(out_dir / "results.json", json.dumps(results, indent=1))
    return results
