"""Issue 19's dynamics table: what moving actors cost each utility, and what masking them gives back.

Reads three benchmark results folders of the same scenes, starts and utilities (the configs
``dynamics_static``, ``dynamics_actors`` and ``dynamics_masked``: no actors, actors, actors with
``mask_dynamic``) and prints one JSON object (also written as ``--out`` and a Markdown table beside
it): per scene, utility and case the oracle-normalised efficiency (the benchmark's own cell), the
efficiency relative to the static scene from the same starts (ratio of sums, 95 % BCa interval
paired by start), the final coverage, the share of the map's occupied voxels (p > 0.5) where the
ground truth is empty at the end, the collisions, and (from the actors-on traces, every third view re-rendered) the
share of pixels that see an actor within the map's range; per utility the same ratio pooled over
the scenes and whether it meets the target (>= 0.95 with masking).

Usage: python eval/dynamics_table.py [--results eval/results] [--off F] [--on F] [--masked F]
       [--out eval/results/dynamics.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from l2s_mj.benchmark.statistics import bootstrap_ci, mean_cell, ratio_of_sums
from l2s_mj.errors import L2SError
from l2s_mj.io import atomic_write_text
from l2s_mj.sensor.noises import NOISE_FREE

CASES = {"off": "dynamics_static", "on": "dynamics_actors", "on_masked": "dynamics_masked"}
TARGET = 0.95
EXPOSURE_EVERY = 3  # actor exposure from every third step's view (a mean over 21 of 61 frames)


def _episodes(results: dict) -> dict:
    """{(scene, utility): [episode result by start index]} of the noise-free episodes."""
    table = {}
    for episode in results["episodes"]:
        if episode["noise"] == NOISE_FREE:
            table.setdefault((episode["scene"], episode["utility"]), {})[episode["start_index"]] = episode
    return {key: [starts[k] for k in sorted(starts)] for key, starts in table.items()}


def actor_exposure(trace_path: Path) -> float:
    """Mean share of a trace's depth pixels that see an actor within the map's range (re-rendered
    from every ``EXPOSURE_EVERY``-th pose at its step's scene time)."""
    from l2s_mj.episode import EpisodeConfig, Trace, World
    from l2s_mj.mapping import SensorModel

    trace = Trace.load(trace_path)
    world = World(EpisodeConfig(**(trace.config | {"rerun_path": None})))
    max_range = SensorModel().max_range
    try:
        shares = []
        for step, pose in list(enumerate(trace.poses))[::EXPOSURE_EVERY]:
            world.set_step(step)
            ranges = world.sensor.truth(pose).ranges()
            shares.append(float(np.mean(world.dynamics.actor_pixels(world.sensor.camera, pose) & (ranges < max_range))))
        return float(np.mean(shares))
    finally:
        world.close()


def _relative(case: list, static: list) -> dict:
    a = np.array([e["efficiency"] for e in case])
    b = np.array([e["efficiency"] for e in static])
    return {"ratio": float(ratio_of_sums(a, b)), "ci95": bootstrap_ci(a, b, statistic=ratio_of_sums), "starts": len(a)}


def dynamics_table(results_root: Path, cases: dict = CASES) -> dict:
    """The table of ``cases`` ({"off", "on", "on_masked"} -> results folder under ``results_root``)."""
    loaded = {case: json.loads((results_root / folder / "results.json").read_text()) for case, folder in cases.items()}
    episodes = {case: _episodes(results) for case, results in loaded.items()}
    static = episodes["off"]
    scenes = loaded["off"]["config"]["scenes"]
    utilities = loaded["off"]["config"]["utilities"]
    for case, results in loaded.items():
        if results["config"]["scenes"] != scenes or results["config"]["utilities"] != utilities or \
                results["config"]["episodes"] != loaded["off"]["config"]["episodes"]:
            raise SystemExit(f"dynamics table: {cases[case]} has other scenes, utilities or starts than {cases['off']}")
    cells = {}
    for scene in scenes:
        for utility in utilities:
            row = {}
            for case, results in loaded.items():
                runs = episodes[case][(scene, utility)]
                efficiency = results["efficiency"][scene][utility]
                row[case] = {
                    "efficiency_normalised": efficiency["normalised"], "efficiency_normalised_ci95": efficiency["normalised_ci95"],
                    "relative_to_static": _relative(runs, static[(scene, utility)]),
                    "coverage_final": results["coverage"][scene][utility]["final"],
                    "wrongly_occupied_fraction": mean_cell([e["wrongly_occupied"]["fraction"] for e in runs]),
                    "wrongly_occupied_voxels": float(np.mean([e["wrongly_occupied"]["voxels"] for e in runs])),
                    "collisions": int(sum(e["collisions"] for e in runs)),
                }
                if case == "on":
                    folder = results_root / cases[case] / "episodes" / scene / utility
                    row[case]["actor_pixels_in_range"] = mean_cell(
                        [actor_exposure(folder / str(e["start_index"]) / "trace.json") for e in runs])
            cells.setdefault(scene, {})[utility] = row
    pooled = {}
    for utility in utilities:
        pooled[utility] = {}
        for case in ("on", "on_masked"):
            runs = [e for scene in scenes for e in episodes[case][(scene, utility)]]
            base = [e for scene in scenes for e in static[(scene, utility)]]
            pooled[utility][case] = _relative(runs, base)
        masked = pooled[utility]["on_masked"]["ratio"]
        pooled[utility]["meets_target_with_masking"] = bool(masked >= TARGET)
    actors = loaded["on"]["config"]["episode"]["actors"]
    return {"cases": cases, "actors": actors, "scenes": scenes, "utilities": utilities,
            "starts": loaded["off"]["config"]["episodes"], "steps": loaded["off"]["config"]["episode"]["steps"],
            "target": f"relative efficiency with masking >= {TARGET}", "cells": cells, "pooled": pooled,
            "wall_time_s": {case: results["wall_time_s"] for case, results in loaded.items()},
            "machine": loaded["on"]["machine"], "git_commit": {case: r["git_commit"] for case, r in loaded.items()}}


def _interval(ci) -> str:
    return "-" if ci is None else f"[{ci[0]:.2f}, {ci[1]:.2f}]"


def markdown(table: dict) -> str:
    actors = table["actors"]
    lines = [f"# Dynamics: {actors['pedestrians']} pedestrians and {actors['vehicles']} vehicles, "
             f"{actors['step_seconds']:g} s of scene time per step",
             "",
             f"{table['starts']} manifest starts x {table['steps']} steps per scene; `python eval/dynamics_table.py`. "
             "eff: efficiency / the same case's oracle (ratio of means). vs static: efficiency / the static "
             "scene's from the same starts (ratio of sums, 95 % BCa). wrong occ.: share of the map's "
             "occupied voxels (p > 0.5) with no ground-truth solid within one voxel at the end. actor pixels in "
             "range: mean share of the depth pixels that see an actor closer than the map's 20 m range (actors on, "
             "every third step).",
             "",
             "| scene | utility | eff off | eff on | eff masked | vs static on | vs static masked | coverage off / on / masked "
             "| wrong occ. off / on / masked | collisions off / on / masked | actor pixels in range |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for scene, rows in table["cells"].items():
        for utility, row in rows.items():
            off, on, masked = row["off"], row["on"], row["on_masked"]
            lines.append(
                f"| {scene} | {utility} | {off['efficiency_normalised']:.3f} | {on['efficiency_normalised']:.3f} | "
                f"{masked['efficiency_normalised']:.3f} | {on['relative_to_static']['ratio']:.3f} "
                f"{_interval(on['relative_to_static']['ci95'])} | {masked['relative_to_static']['ratio']:.3f} "
                f"{_interval(masked['relative_to_static']['ci95'])} | "
                + " / ".join(f"{row[c]['coverage_final']['mean']:.3f}" for c in ("off", "on", "on_masked")) + " | "
                + " / ".join(f"{100 * row[c]['wrongly_occupied_fraction']['mean']:.2f} %" for c in ("off", "on", "on_masked"))
                + " | " + " / ".join(str(row[c]["collisions"]) for c in ("off", "on", "on_masked"))
                + f" | {100 * on['actor_pixels_in_range']['mean']:.2f} % |")
    lines += ["", "Pooled over the scenes (efficiency relative to the static scene, paired by start):", "",
              "| utility | actors on | actors on, masked | masked >= 0.95 |", "| --- | --- | --- | --- |"]
    for utility, row in table["pooled"].items():
        lines.append(f"| {utility} | {row['on']['ratio']:.3f} {_interval(row['on']['ci95'])} | "
                     f"{row['on_masked']['ratio']:.3f} {_interval(row['on_masked']['ci95'])} | "
                     f"{'yes' if row['meets_target_with_masking'] else 'no'} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "dynamics.json")
    for case, folder in CASES.items():
        parser.add_argument(f"--{case.replace('on_', '')}", dest=case, default=folder, help=f"results folder ({folder})")
    args = parser.parse_args(argv)
    try:
        table = dynamics_table(args.results, {case: getattr(args, case) for case in CASES})
    except (L2SError, OSError, KeyError, ValueError) as error:
        print(f"dynamics_table: {args.results}: {error} (the actors-on traces are the bench's local "
              f"episodes/ folders, not committed: rerun the dynamics configs first)", file=sys.stderr)
        return 2
    text = json.dumps(table, indent=1)
    atomic_write_text(args.out, text + "\n")
    atomic_write_text(args.out.with_suffix(".md"), markdown(table))
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
