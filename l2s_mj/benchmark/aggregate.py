"""The paper's tables from episode results: efficiency (Table 2), time per step (Table 3), noise (Table 4)."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

PHASES = ("render", "integrate", "score", "select")


def _by(results, *keys):
    groups = defaultdict(list)
    for result in results:
        groups[tuple(result[key] for key in keys)].append(result)
    return groups


def efficiency_table(results: list[dict]) -> dict:
    """Per scene and utility: mean and std of efficiency over episodes, normalised by the oracle's mean."""
    clean = [r for r in results if r["noise"] == "none"]
    table = defaultdict(dict)
    for (scene, utility), group in sorted(_by(clean, "scene", "utility").items()):
        values = np.array([r["efficiency"] for r in group])
        table[scene][utility] = {"mean": float(values.mean()), "std": float(values.std()), "episodes": len(values)}
    for scene, row in table.items():
        oracle = row.get("oracle", {}).get("mean")
        for cell in row.values():
            cell["normalised"] = float(cell["mean"] / oracle) if oracle else None
            cell["normalised_std"] = float(cell["std"] / oracle) if oracle else None
    return dict(table)


def timing_table(results: list[dict]) -> dict:
    """Per utility: mean seconds per step, total and per phase, over all noise-free episodes."""
    clean = [r for r in results if r["noise"] == "none"]
    table = {}
    for (utility,), group in sorted(_by(clean, "utility").items()):
        phases = {phase: float(np.mean([r["phase_times"].get(phase, 0.0) for r in group])) for phase in PHASES}
        table[utility] = {"step": float(sum(phases.values())), **phases}
    return table


def noise_table(results: list[dict]) -> dict:
    """Per noise case and utility: efficiency of the noisy run's viewpoints replayed with true depth,
    divided by the noise-free run from the same start (mean over scenes and episodes)."""
    clean = {(r["scene"], r["utility"], r["start_index"]): r["efficiency"] for r in results if r["noise"] == "none"}
    table = defaultdict(dict)
    for (noise, utility), group in sorted(_by([r for r in results if r["noise"] != "none"], "noise", "utility").items()):
        ratios = [
            r["replay_efficiency"] / clean[(r["scene"], r["utility"], r["start_index"])]
            for r in group
            if clean.get((r["scene"], r["utility"], r["start_index"]))
        ]
        table[noise][utility] = {
            "ratio_mean": float(np.mean(ratios)) if ratios else None,
            "ratio_std": float(np.std(ratios)) if ratios else None,
            "episodes": len(ratios),
            "collisions": int(sum(r["collisions"] for r in group)),
        }
    return dict(table)


def obs_surf_curves(results: list[dict]) -> dict:
    """Per scene and utility: mean and std of ObsSurf(M_t) over episodes (noise-free), per step."""
    curves = defaultdict(dict)
    for (scene, utility), group in sorted(_by([r for r in results if r["noise"] == "none"], "scene", "utility").items()):
        values = np.array([r["obs_surf"] for r in group], dtype=np.float64)
        curves[scene][utility] = {"mean": values.mean(axis=0).tolist(), "std": values.std(axis=0).tolist()}
    return dict(curves)
