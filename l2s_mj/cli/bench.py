"""``l2s bench``: the paper's tables from one command (process pool or Ray cluster)."""

from __future__ import annotations

import json
import os

from l2s_mj.benchmark import load_config, run_benchmark
from l2s_mj.benchmark.report import summary_table
from l2s_mj.errors import L2SError


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark config and write results/<name>/")
    parser.add_argument("--config", default="quick", help="config name in eval/configs/ or a TOML path")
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
    parser.add_argument("--json", action="store_true", help="print the tables as JSON instead of a summary")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args) -> int:
    config = load_config(args.config, episodes=args.episodes, steps=args.steps, checkpoint=args.checkpoint,
                         inference_dtype=args.inference_dtype)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise L2SError(f"--workers must be >= 1, got {workers}")
    out = args.out or f"results/{config.name}"
    results = run_benchmark(config, out, workers=workers, ray_address=args.ray, show_progress=not args.quiet,
                            force=args.force)
    if args.json:
        keys = ("config", "wall_time_s", "episodes_run", "efficiency", "timing", "noise", "spearman")
        print(json.dumps({key: results[key] for key in keys}, indent=1))
    else:
        print(summary_table(results))
        print(f"report: {out}/report.md  ({results['episodes_run']} episodes run, {results['wall_time_s']:.0f} s)")
    if results["failed_episodes"]:
        first = results["failed_episodes"][0]
        raise L2SError(f"{len(results['failed_episodes'])} episodes failed, recorded in {out}/results.json "
                       f"(first: {first['failed']})")
    return 0
