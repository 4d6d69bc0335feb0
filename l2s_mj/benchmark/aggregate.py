"""The tables from episode results: efficiency (Table 2), time per step (Table 3), noise (Table 4),
oracle-free coverage metrics, paired differences against the best baseline and the oracle check.

Every cell carries the episodes behind it and a 95 % bootstrap interval over starts
(``statistics``). Coverage C_t = ObsSurf(M_t) / |Surf|; its AUC is the mean of C_t over
t = 0..T (0-1).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from l2s_mj.benchmark.config import DEFAULT_VARIANT
from l2s_mj.benchmark.statistics import (
    bootstrap_ci,
    mean_cell,
    paired_difference,
    performance_profile,
    pooled_iqm,
    probability_of_improvement,
    ratio_of_sums,
    stratified_bootstrap_ci,
)
from l2s_mj.sensor.noises import NOISE_FREE
from l2s_mj.utilities.registry import LEARNED, ORACLE, RANDOM

PHASES = ("render", "integrate", "score", "select")
PROFILE_POINTS = 101  # thresholds of the performance profile, from 0 to the highest score
NOT_BASELINES = (ORACLE, LEARNED, RANDOM)
COVERAGE_MILESTONES = (0.5, 0.8)


def _by(results, *keys):
    groups = defaultdict(list)
    for result in results:
        groups[tuple(result[key] for key in keys)].append(result)
    return groups


def _clean_by_start(results: list[dict]) -> dict:
    """{scene: {utility: {start_index: result}}} of the noise-free episodes."""
    table = defaultdict(lambda: defaultdict(dict))
    for result in results:
        if result["noise"] == NOISE_FREE:
            table[result["scene"]][result["utility"]][result["start_index"]] = result
    return table


def coverage(result: dict) -> np.ndarray:
    """C_t of one episode (ObsSurf / |Surf|)."""
    return np.asarray(result["obs_surf"], dtype=np.float64) / max(int(result["surface_voxels"]), 1)


def efficiency_table(results: list[dict]) -> dict:
    """Per scene and utility: efficiency over episodes normalised by the oracle, both as the paper's
    ratio of means (``normalised``, with a paired bootstrap interval) and per start (utility / oracle
    on the same start, ``per_start``)."""
    table = {}
    for scene, row in sorted(_clean_by_start(results).items()):
        oracle = row.get(ORACLE, {})
        table[scene] = {}
        for utility, runs in sorted(row.items()):
            values = np.array([runs[s]["efficiency"] for s in sorted(runs)])
            cell = {"mean": float(values.mean()), "std": float(values.std()), "episodes": len(values)}
            paired = np.array([[runs[s]["efficiency"], oracle[s]["efficiency"]] for s in sorted(runs) if s in oracle])
            oracle_mean = float(paired[:, 1].mean()) if len(paired) else 0.0
            cell["normalised"] = float(ratio_of_sums(paired[:, 0], paired[:, 1])) if oracle_mean else None
            cell["normalised_std"] = float(paired[:, 0].std() / oracle_mean) if oracle_mean else None
            cell["normalised_ci95"] = bootstrap_ci(paired[:, 0], paired[:, 1], statistic=ratio_of_sums) if oracle_mean else None
            ratios = [a / b for a, b in paired if b > 0]
            cell["per_start"] = mean_cell(ratios)
            table[scene][utility] = cell
    return table


def _steps_to(curve: np.ndarray, target: float) -> int | None:
    reached = np.flatnonzero(curve >= target)
    return int(reached[0]) if len(reached) else None


def coverage_table(results: list[dict]) -> dict:
    """Per scene and utility: coverage AUC, final coverage, steps to 50 % / 80 % of the oracle's final
    coverage on the same start (mean over the starts that reach it, and how many do), and the
    share of steps on plateaus."""
    table = {}
    for scene, row in sorted(_clean_by_start(results).items()):
        oracle = row.get(ORACLE, {})
        table[scene] = {}
        for utility, runs in sorted(row.items()):
            curves = {start: coverage(result) for start, result in runs.items()}
            cell = {
                "auc": mean_cell([curve.mean() for curve in curves.values()]),
                "final": mean_cell([curve[-1] for curve in curves.values()]),
                "plateau_fraction": mean_cell([len(r.get("plateau_steps", [])) / len(r["obs_surf"]) for r in runs.values()]),
            }
            for milestone in COVERAGE_MILESTONES:
                steps = [_steps_to(curve, milestone * coverage(oracle[start])[-1])
                         for start, curve in curves.items() if start in oracle]
                reached = [s for s in steps if s is not None]
                cell[f"steps_to_{round(100 * milestone)}pct_oracle"] = {
                    "mean": float(np.mean(reached)) if reached else None, "reached": len(reached),
                    "episodes": len(steps)}
            table[scene][utility] = cell
    return table


def best_baseline(efficiency_row: dict) -> str | None:
    """The hand-crafted utility with the highest mean per-start normalised efficiency."""
    baselines = {u: c["per_start"]["mean"] for u, c in efficiency_row.items()
                 if u not in NOT_BASELINES and c["per_start"]["mean"] is not None}
    return max(baselines, key=baselines.get) if baselines else None


def paired_table(results: list[dict], efficiency: dict) -> dict:
    """Per scene: each utility minus the best baseline over the starts both ran, in per-start
    normalised efficiency and in coverage AUC, with intervals, ``resolved`` and starts needed."""
    table = {}
    for scene, row in sorted(_clean_by_start(results).items()):
        best = best_baseline(efficiency.get(scene, {}))
        oracle = row.get(ORACLE, {})
        if best is None or not oracle:
            continue
        table[scene] = {"best_baseline": best, "differences": {}}
        for utility, runs in sorted(row.items()):
            if utility in (ORACLE, best):
                continue
            starts = sorted(s for s in runs if s in row[best] and s in oracle and oracle[s]["efficiency"] > 0)
            if not starts:
                continue
            mine, theirs = _paired_metrics(row, utility, starts), _paired_metrics(row, best, starts)
            table[scene]["differences"][utility] = {metric: paired_difference(mine[metric], theirs[metric])
                                                    for metric in PAIRED_METRICS}
    return table


PAIRED_METRICS = ("per_start_normalised", "coverage_auc")  # what the paired differences compare


def _paired_metrics(row: dict, utility: str, starts: list[int]) -> dict[str, list[float]]:
    """``utility``'s per-start values of each paired metric over ``starts`` of one scene's ``row``:
    efficiency over the oracle's on the same start, coverage AUC."""
    oracle = row[ORACLE]
    return {"per_start_normalised": [row[utility][s]["efficiency"] / oracle[s]["efficiency"] for s in starts],
            "coverage_auc": [coverage(row[utility][s]).mean() for s in starts]}


def against_each(results: list[dict], utility: str) -> dict:
    """``utility`` minus each other utility over the starts both ran (with an oracle episode to
    normalise by): ``scenes`` {scene: {other: cells}} and ``pooled`` {other: cells} over every
    scene's starts, each with per-start normalised efficiency and coverage AUC (paired intervals)."""
    scenes, pooled = {}, defaultdict(lambda: defaultdict(list))
    for scene, row in sorted(_clean_by_start(results).items()):
        oracle = row.get(ORACLE, {})
        if utility not in row:
            continue
        scenes[scene] = {}
        for other in sorted(u for u in row if u != utility):
            starts = sorted(s for s in row[utility] if s in row[other] and s in oracle and oracle[s]["efficiency"] > 0)
            if not starts:
                continue
            mine, theirs = _paired_metrics(row, utility, starts), _paired_metrics(row, other, starts)
            for metric in PAIRED_METRICS:
                pooled[other][(metric, utility)] += mine[metric]
                pooled[other][(metric, other)] += theirs[metric]
            scenes[scene][other] = {metric: paired_difference(mine[metric], theirs[metric]) for metric in PAIRED_METRICS}
    return {"scenes": scenes, "pooled": {other: {metric: paired_difference(values[(metric, utility)], values[(metric, other)])
                                                 for metric in PAIRED_METRICS}
                                         for other, values in sorted(pooled.items())}}


def normalised_auc_scores(results: list[dict]) -> dict:
    """{utility: {scene: [per start]}}: coverage AUC over the oracle's coverage AUC on the same start."""
    scores = defaultdict(dict)
    for scene, row in sorted(_clean_by_start(results).items()):
        oracle = {start: coverage(result).mean() for start, result in row.get(ORACLE, {}).items()}
        for utility, runs in sorted(row.items()):
            values = [coverage(runs[s]).mean() / oracle[s] for s in sorted(runs) if oracle.get(s, 0.0) > 0]
            if values:
                scores[utility][scene] = values
    return dict(scores)


def across_scenes(results: list[dict]) -> dict:
    """One line per utility over every scene of a run (Agarwal et al., NeurIPS 2021): the
    interquartile mean of the per-start oracle-normalised coverage AUC with a stratified bootstrap
    interval (the scenes are the strata), the probability of improvement over the best hand-crafted
    utility (highest IQM) over the scenes both ran, and the performance profile (share of starts,
    scenes weighted alike, whose score exceeds each threshold)."""
    scores = normalised_auc_scores(results)
    if not scores:
        return {}
    cells = {}
    for utility, by_scene in scores.items():
        strata = list(by_scene.values())
        cells[utility] = {"iqm": float(pooled_iqm(strata)), "iqm_ci95": stratified_bootstrap_ci(pooled_iqm, strata),
                          "scenes": len(strata), "starts": sum(map(len, strata))}
    baselines = [u for u in cells if u not in NOT_BASELINES]
    best = max(baselines, key=lambda u: cells[u]["iqm"]) if baselines else None
    for utility, cell in cells.items():
        common = [scene for scene in scores[utility] if best is not None and scene in scores[best]]
        if utility == best or not common:
            continue
        mine, theirs = [scores[utility][s] for s in common], [scores[best][s] for s in common]
        cell["improvement_over_best"] = {"probability": float(probability_of_improvement(mine, theirs)),
                                         "ci95": stratified_bootstrap_ci(probability_of_improvement, mine, theirs),
                                         "scenes": len(common)}
    top = max(max(max(values) for values in by_scene.values()) for by_scene in scores.values())
    thresholds = np.linspace(0.0, max(top, 1.0), PROFILE_POINTS)
    profile = {utility: performance_profile(list(by_scene.values()), thresholds).tolist()
               for utility, by_scene in scores.items()}
    return {"score": "per-start coverage AUC / the oracle's on the same start", "best_baseline": best,
            "utilities": cells, "profile": {"thresholds": thresholds.tolist(), "share_above": profile}}


def oracle_check(results: list[dict]) -> dict:
    """Per scene: starts whose oracle efficiency is 0, and the starts on which another utility's
    coverage AUC beats the oracle's (with both runs' plateau fractions)."""
    table = {}
    for scene, row in sorted(_clean_by_start(results).items()):
        oracle = row.get(ORACLE, {})
        exceptions = []
        for start, run in sorted(oracle.items()):
            oracle_auc = coverage(run).mean()
            for utility, runs in sorted(row.items()):
                if utility == ORACLE or start not in runs or coverage(runs[start]).mean() <= oracle_auc:
                    continue
                exceptions.append({
                    "start_index": start, "utility": utility, "auc": float(coverage(runs[start]).mean()),
                    "oracle_auc": float(oracle_auc),
                    "plateau_fraction": len(runs[start].get("plateau_steps", [])) / len(runs[start]["obs_surf"]),
                    "oracle_plateau_fraction": len(run.get("plateau_steps", [])) / len(run["obs_surf"])})
        beaten = {e["start_index"] for e in exceptions}
        table[scene] = {"starts": len(oracle), "oracle_zero_efficiency": sum(r["efficiency"] == 0 for r in oracle.values()),
                        "oracle_auc_best_share": (1.0 - len(beaten) / len(oracle)) if oracle else None,
                        "exceptions": exceptions}
    return table


def timing_table(results: list[dict]) -> dict:
    """Per utility: mean seconds per step, total and per phase, over all noise-free episodes (the
    step's interval over episodes)."""
    clean = [r for r in results if r["noise"] == NOISE_FREE]
    table = {}
    for (utility,), group in sorted(_by(clean, "utility").items()):
        phases = {phase: float(np.mean([r["phase_times"].get(phase, 0.0) for r in group])) for phase in PHASES}
        steps = [sum(r["phase_times"].get(phase, 0.0) for phase in PHASES) for r in group]
        table[utility] = {"step": float(sum(phases.values())), **phases, "step_ci95": bootstrap_ci(steps),
                          "episodes": len(group)}
    return table


def noise_table(results: list[dict]) -> dict:
    """Per noise case and utility: efficiency of the noisy run's viewpoints replayed with true depth,
    divided by the noise-free run from the same start (mean over scenes and episodes)."""
    clean = {(r["scene"], r["utility"], r["start_index"]): r["efficiency"] for r in results if r["noise"] == NOISE_FREE}
    table = defaultdict(dict)
    for (noise, utility), group in sorted(_by([r for r in results if r["noise"] != NOISE_FREE], "noise", "utility").items()):
        ratios = [
            r["replay_efficiency"] / clean[(r["scene"], r["utility"], r["start_index"])]
            for r in group
            if clean.get((r["scene"], r["utility"], r["start_index"]))
        ]
        table[noise][utility] = {
            "ratio_mean": float(np.mean(ratios)) if ratios else None,
            "ratio_std": float(np.std(ratios)) if ratios else None,
            "ratio_ci95": bootstrap_ci(ratios),
            "episodes": len(ratios),
            "collisions": int(sum(r["collisions"] for r in group)),
        }
    return dict(table)


def obs_surf_curves(results: list[dict]) -> dict:
    """Per scene and utility: mean and std of ObsSurf(M_t) over episodes (noise-free), per step."""
    curves = defaultdict(dict)
    for (scene, utility), group in sorted(_by([r for r in results if r["noise"] == NOISE_FREE], "scene", "utility").items()):
        values = np.array([r["obs_surf"] for r in group], dtype=np.float64)
        curves[scene][utility] = {"mean": values.mean(axis=0).tolist(), "std": values.std(axis=0).tolist()}
    return dict(curves)


def is_paper_run(result: dict) -> bool:
    """The paper's planner: greedy over teleporting moves (results before variants count as it)."""
    return result.get("variant", DEFAULT_VARIANT) == DEFAULT_VARIANT


def _travel(result: dict) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in result.get("travel_m", [])], dtype=np.float64)


def _step_seconds(result: dict) -> float:
    return float(sum(result["phase_times"].values()))


def _beyond_cell(runs: dict) -> dict:
    """Coverage, path length, coverage AUC per 100 m and step time of one variant's runs (by start)."""
    starts = sorted(runs)
    aucs = [coverage(runs[s]).mean() for s in starts]
    paths = [float(np.nansum(_travel(runs[s]))) for s in starts]
    per_100m = [auc / (path / 100.0) for auc, path in zip(aucs, paths) if path > 0]
    return {
        "coverage_auc": mean_cell(aucs),
        "final_coverage": mean_cell([coverage(runs[s])[-1] for s in starts]),
        "path_m": mean_cell(paths),
        "coverage_auc_per_100m": mean_cell(per_100m),
        "step_s": mean_cell([_step_seconds(runs[s]) for s in starts]),
        "path_collisions": int(sum(runs[s].get("path_collisions", 0) for s in starts)),
        "unreachable_steps": int(sum(runs[s].get("unreachable_steps", 0) for s in starts)),
        "fallback_steps": int(sum(runs[s].get("fallback_steps", 0) for s in starts)),
        "budget_steps": int(sum(runs[s].get("budget_steps", 0) for s in starts)),
        "collisions": int(sum(runs[s]["collisions"] for s in starts)),
    }


def _against_teleport(runs: dict, teleport: dict) -> dict | None:
    """A variant against greedy/teleport of the same utility on the same starts: the AUC difference
    and the per-start ratios of AUC, AUC per 100 m and step time, each with its interval."""
    starts = sorted(s for s in runs if s in teleport)
    if not starts:
        return None
    auc = {name: [coverage(group[s]).mean() for s in starts] for name, group in (("variant", runs), ("teleport", teleport))}
    path = {name: [float(np.nansum(_travel(group[s]))) for s in starts] for name, group in (("variant", runs), ("teleport", teleport))}
    efficient = [(a / p) / (b / q) for a, p, b, q in zip(auc["variant"], path["variant"], auc["teleport"], path["teleport"])
                 if p > 0 and q > 0 and b > 0]
    return {
        "coverage_auc_difference": paired_difference(auc["variant"], auc["teleport"]),
        "coverage_auc_ratio": mean_cell([a / b for a, b in zip(auc["variant"], auc["teleport"]) if b > 0]),
        "auc_per_100m_ratio": mean_cell(efficient),
        "step_time_ratio": mean_cell([_step_seconds(runs[s]) / _step_seconds(teleport[s]) for s in starts
                                      if _step_seconds(teleport[s]) > 0]),
    }


def beyond_table(results: list[dict]) -> dict:
    """Per scene, utility and "planner/motion" variant (noise-free): ``_beyond_cell``, and for each
    variant but greedy/teleport its comparison with greedy/teleport (``vs_teleport``)."""
    groups = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for result in results:
        if result["noise"] == NOISE_FREE:
            groups[result["scene"]][result["utility"]][result.get("variant", DEFAULT_VARIANT)][result["start_index"]] = result
    table = {}
    for scene, utilities in sorted(groups.items()):
        rows = {}
        for utility, variants in sorted(utilities.items()):
            if set(variants) == {DEFAULT_VARIANT}:
                continue
            rows[utility] = {}
            for variant, runs in sorted(variants.items()):
                cell = _beyond_cell(runs)
                if variant != DEFAULT_VARIANT and DEFAULT_VARIANT in variants:
                    cell["vs_teleport"] = _against_teleport(runs, variants[DEFAULT_VARIANT])
                rows[utility][variant] = cell
        if rows:
            table[scene] = rows
    return table


def beyond_pooled(results: list[dict]) -> dict:
    """Per utility and variant, ``_against_teleport`` over every (scene, start) pair of the config:
    the comparison across scenes that one scene's few starts cannot resolve."""
    groups = defaultdict(lambda: defaultdict(dict))
    for result in results:
        if result["noise"] == NOISE_FREE:
            key = (result["scene"], result["start_index"])
            groups[result["utility"]][result.get("variant", DEFAULT_VARIANT)][key] = result
    table = {}
    for utility, variants in sorted(groups.items()):
        if DEFAULT_VARIANT not in variants or len(variants) == 1:
            continue
        table[utility] = {variant: _against_teleport(runs, variants[DEFAULT_VARIANT])
                          for variant, runs in sorted(variants.items()) if variant != DEFAULT_VARIANT}
    return table


def coverage_distance_curves(results: list[dict]) -> dict:
    """Per scene, utility and variant: each start's (cumulative path m, coverage) points, noise-free."""
    curves = defaultdict(lambda: defaultdict(dict))
    for result in results:
        if result["noise"] != NOISE_FREE or not result.get("travel_m"):
            continue
        distance = np.cumsum(np.nan_to_num(_travel(result)))
        variant = result.get("variant", DEFAULT_VARIANT)
        curves[result["scene"]][f"{result['utility']}@{variant}"][result["start_index"]] = {
            "distance_m": distance.tolist(), "coverage": coverage(result).tolist()}
    return {scene: dict(rows) for scene, rows in curves.items()}
