"""``l2s bench``: the paper's tables from one command (process pool or Ray cluster)."""

from __future__ import annotations

import json
import os
import sys

from l2s_mj.benchmark import load_config, run_benchmark
from l2s_mj.benchmark.config import resolved
from l2s_mj.benchmark.report import against_lines, summary_table
from l2s_mj.benchmark.reuse import read_baselines, reusable, with_added
from l2s_mj.errors import L2SError


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark config and write results/<name>/")
    parser.add_argument("--config", default="quick", help="config name (l2s_mj/benchmark/configs/) or a TOML path")
    parser.add_argument("--out", help="output folder (default results/<config name>); a non-empty folder must "
                        "hold this config's earlier results")
    parser.add_argument("--force", action="store_true",
                        help="write into a non-empty --out of other files (they are kept)")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes (default: cores)")
    parser.add_argument("--ray", metavar="ADDRESS", help="run episodes as Ray tasks ('local' starts one here)")
    parser.add_argument("--episodes", type=int, help="override the config's episodes per scene")
    parser.add_argument("--steps", type=int, help="override the config's steps per episode")
    parser.add_argument("--checkpoint", help="learned utility checkpoint (default: the shipped one)")
    parser.add_argument("--inference-dtype", help="override the config's inference_dtype (auto, float32 or bfloat16: "
                        "the learned utility's precision)")
    parser.add_argument("--add", action="append", metavar="UTILITY", default=[],
                        help="score this utility (a registry name, entry point or package.module:Class; repeatable) "
                        "against the stored results of --baselines: their episodes whose key still matches are "
                        "reused, only the new ones run")
    parser.add_argument("--baselines", metavar="DIR",
                        help="the stored results --add reuses (a results folder or its results.json; "
                        "default eval/results/<config name>, the committed runs of a checkout)")
    parser.add_argument("--json", action="store_true", help="print the tables as JSON instead of a summary")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args) -> int:
    config = load_config(args.config, episodes=args.episodes, steps=args.steps, checkpoint=args.checkpoint,
                         inference_dtype=args.inference_dtype)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise L2SError(f"--workers must be >= 1, got {workers}")
    if args.baselines and not args.add:
        raise L2SError("--baselines needs --add (the utilities to score against them)")
    reuse = None
    if args.add:
        config, reuse = _with_baselines(config, args.add, args.baselines or f"eval/results/{config.name}")
    out = args.out or f"results/{config.name}"
    results = run_benchmark(config, out, workers=workers, ray_address=args.ray, show_progress=not args.quiet,
                            force=args.force, reuse=reuse, added=tuple(args.add))
    if args.json:
        keys = ("config", "wall_time_s", "episodes_run", "efficiency", "timing", "noise", "spearman", "across_scenes",
                *(("against",) if args.add else ()))
        print(json.dumps({key: results[key] for key in keys}, indent=1))
    else:
        print(summary_table(results))
        for utility in args.add:
            print("\n".join(["", *against_lines(results, utility)]))
        print(f"report: {out}/report.md  ({results['episodes_run']} episodes run, {results['wall_time_s']:.0f} s)")
    if results["failed_episodes"]:
        first = results["failed_episodes"][0]
        raise L2SError(f"{len(results['failed_episodes'])} episodes failed, recorded in {out}/results.json "
                       f"(first: {first['failed']})")
    return 0


def _with_baselines(config, added: list[str], baselines: str):
    """The config with the added utilities and the stored results it reuses; the stored episodes
    whose key no longer matches are named, with the reason, on stderr (they run again)."""
    stored = read_baselines(baselines)
    config = resolved(with_added(config, added, stored))
    reuse, stale = reusable(config, stored)
    print(f"bench --add: {len(reuse)} stored episodes of {baselines} reused", file=sys.stderr)
    for line in stale:
        print(f"bench --add: {line}; it runs again", file=sys.stderr)
    return config, reuse
