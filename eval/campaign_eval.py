"""Checkpoints on the evaluation cities' held-out sets: global and within-step Spearman, top-1 regret.

    python eval/campaign_eval.py --checkpoints learned.pt cities_finetuned.pt campaigns/scorenet/best.pt \
        [--episodes 2 --steps 100 --width 320 --height 240 --workers 1] [--out build/campaign_eval] \
        [--campaign campaigns/scorenet.toml] [--json eval/results/campaign_eval.json]

The held-out sets are ``learning.cities.heldout_sets`` (as in ``eval/ablation.py``, issue 25's
"today" column): ``--episodes`` oracle-driven datagen episodes of ``--steps`` steps at seed 100 on
washington2 (a fresh set of the training city) and on every scene of
``learning.cities.EVALUATION_SCENES``, generated into ``--out`` (resumable; same seed, same samples). A bare checkpoint name is looked up among the
shipped checkpoints. Prints one JSON object: per checkpoint and scene the rows of ``l2s
eval-model`` (Spearman's rho, loss, within-step Spearman, top-1 regret, samples), the CPU and the
inference dtype. With ``--campaign``, also each checkpoint's metrics on that campaign's development
set (the layouts its selection rule reads; never an evaluation scene), read from or generated into
the campaign's work folder: the comparison that decides whether a campaign checkpoint ships.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec
from l2s_mj.io import atomic_write_json
from l2s_mj.learning.cities import HELDOUT_SEED, heldout_sets
from l2s_mj.utilities.learned import find_checkpoint


def development_rows(args, checkpoints: list[Path], autocast: bool) -> dict:
    """Each checkpoint's pooled development metrics on the campaign's development set."""
    from l2s_mj.learning.campaign import (
        CampaignConfig,
        default_folders,
        development_metrics,
        development_set,
        predict_scores,
    )
    from l2s_mj.scorenet import load_checkpoint

    config = CampaignConfig.from_toml(args.campaign)
    _, work = default_folders(Path(args.campaign))
    development = development_set(config, work, args.workers, progress=False)
    rows = {}
    for name, path in zip(args.checkpoints, checkpoints):
        model, meta = load_checkpoint(path)
        rows[name] = development_metrics(lambda inputs: predict_scores(model, meta, inputs, autocast=autocast),
                                         development)["all"]
    return {"campaign": args.campaign, "rows": rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", nargs="+", required=True)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", default="build/campaign_eval")
    parser.add_argument("--json", default=None, help="also write the JSON here")
    parser.add_argument("--inference-dtype", default="auto")
    parser.add_argument("--campaign", default=None, help="a campaign file: also report its development set")
    args = parser.parse_args(argv)

    import torch

    from l2s_mj.learning.campaign import machine
    from l2s_mj.learning.evaluate import evaluate_checkpoint
    from l2s_mj.utilities.learned import BFLOAT16, resolve_inference_dtype

    try:
        checkpoints = [find_checkpoint(name) for name in args.checkpoints]
        missing = [name for name, path in zip(args.checkpoints, checkpoints) if path is None]
        if missing:
            raise L2SError(f"checkpoint {missing[0]!r} not found (a path or a shipped checkpoint's file name)")
        dtype = resolve_inference_dtype(args.inference_dtype)
        started = time.perf_counter()
        folders = heldout_sets(Path(args.out), args.episodes, args.steps, CameraSpec(args.width, args.height),
                               args.workers)
        scenes = {str(folder): scene for scene, folder in folders.items()}
        results = {}
        for name, path in zip(args.checkpoints, checkpoints):
            rows = evaluate_checkpoint(path, list(folders.values()),
                                       autocast_dtype=torch.bfloat16 if dtype == BFLOAT16 else None)["rows"]
            results[name] = {scenes[row["dataset"]]: {key: row[key] for key in
                                                      ("spearman", "within_step_spearman", "top1_regret", "loss",
                                                       "samples")} for row in rows}
        development = development_rows(args, checkpoints, dtype == BFLOAT16) if args.campaign else None
    except L2SError as error:
        print(f"campaign_eval: error: {error}", file=sys.stderr)
        return 2
    output = {"benchmark": "campaign_eval", "command": "python eval/campaign_eval.py " + " ".join(argv or sys.argv[1:]),
              "machine": machine(), "inference_dtype": dtype, "heldout_seed": HELDOUT_SEED,
              "episodes_per_scene": args.episodes, "steps": args.steps, "camera": [args.width, args.height],
              "seconds": round(time.perf_counter() - started, 1), "checkpoints": results,
              "development": development}
    print(atomic_write_json(args.json, output) if args.json else json.dumps(output, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
