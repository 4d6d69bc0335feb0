"""Issue 26's target: a plugin utility of a separate package scored against the committed baselines
(``l2s bench --add``) in at most 1/5 of the time of the whole benchmark run, with its paired intervals.

    python eval/bench_add.py [--config catalogue] [--baselines eval/results/catalogue] [--workers 2] \
        [--out eval/results/bench_add.json]

Installs ``examples/my_utility`` (a package of its own, offline) into a temporary folder, then in one
run on this machine: ``l2s bench --config CONFIG`` whole, and ``l2s bench --config CONFIG --add
unknown_ahead --baselines BASELINES`` (the plugin found by its entry point), each in its own process
with the same workers. Prints JSON: wall and CPU seconds of both runs and their ratio, the episodes
the add run ran and reused, and the plugin's paired rows against every baseline (difference and
interval, the number of starts behind each).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from l2s_mj.executor import cpu_model
from l2s_mj.io import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my_utility"
PLUGIN = "unknown_ahead"


def install_example(into: Path) -> Path:
    """``pip install`` of the example package into ``into`` (no index, no build isolation)."""
    source = into / "source"
    shutil.copytree(EXAMPLE, source)
    target = into / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-index", "--no-deps",
                    "--no-build-isolation", "--target", str(target), str(source)], check=True, capture_output=True)
    return target


def timed_bench(arguments: list[str], env: dict, temp: Path) -> dict:
    """One ``l2s bench`` process: its wall and CPU seconds (its children included); its command as
    recorded names the temporary folder ``TEMP``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "l2s_mj", "bench", *arguments, "--quiet"], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode:
        raise SystemExit(f"bench_add: l2s bench {' '.join(arguments)} failed (exit {done.returncode}): "
                         f"{done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ''}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"command": ("l2s bench " + " ".join(arguments)).replace(str(temp), "TEMP"), "wall_seconds": round(wall, 1), "cpu_seconds": round(cpu, 1)}


def plugin_rows(results: dict) -> dict:
    """What the add run says about the plugin: its episodes among those ran and reused, and its paired
    differences against every other utility over every scene's starts pooled."""
    mine = [e for e in results["episodes"] if e["utility"] == PLUGIN]
    return {"episodes_total": results["episodes_total"], "episodes_run": results["episodes_run"],
            "plugin_episodes": len(mine), "against_pooled": results["against"][PLUGIN]["pooled"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="catalogue")
    parser.add_argument("--baselines", default=None, help="default eval/results/CONFIG")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    baselines = args.baselines or f"eval/results/{args.config}"
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-add-") as temp:
        temp = Path(temp)
        site = install_example(temp)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]).rstrip(
            os.pathsep), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        common = ["--config", args.config, "--workers", str(args.workers)]
        whole = timed_bench([*common, "--out", str(temp / "whole")], env, temp)
        added = timed_bench([*common, "--add", PLUGIN, "--baselines", baselines, "--out", str(temp / "added")], env,
                            temp)
        results = json.loads((temp / "added" / "results.json").read_text())
    output = {"benchmark": "bench_add", "command": "python eval/bench_add.py " + " ".join(
        sys.argv[1:] if argv is None else argv), "config": args.config, "baselines": baselines, "plugin": PLUGIN,
        "cpu": cpu_model(), "cores": os.cpu_count(), "load_average_start": list(load_before),
        "load_average_end": list(os.getloadavg()), "whole": whole, "add": added,
        "wall_ratio": round(added["wall_seconds"] / whole["wall_seconds"], 3),
        "cpu_ratio": round(added["cpu_seconds"] / whole["cpu_seconds"], 3), "target_ratio": 0.2,
        **plugin_rows(results)}
    print(atomic_write_json(args.out, output) if args.out else json.dumps(output, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
