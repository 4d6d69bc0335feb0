"""Spearman's rho of a checkpoint in float32 and in bfloat16 on held-out datasets (issue 16: the
default precision may move rho by at most 0.005); JSON.

    python eval/inference_dtype.py --data DIR... [--checkpoint CKPT]

Each dataset folder (``l2s datagen`` output) gives the rows of ``l2s eval-model``, computed once
per precision (a row whose oracle scores are all equal has no rho); the report names the precision
``auto`` resolves to on this machine.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from l2s_mj.executor import cpu_model
from l2s_mj.utilities.learned import BFLOAT16_CPU_FLAGS, DEFAULT_CHECKPOINT, resolve_inference_dtype

RHO_TOLERANCE = 0.005


def cpu_with_flags() -> str:
    text = Path("/proc/cpuinfo").read_text()
    model = cpu_model()
    flags = [flag for flag in BFLOAT16_CPU_FLAGS if f" {flag}" in text]
    return f"{model} ({', '.join(flags) or 'no bfloat16 flags'})"


def main(argv=None) -> int:
    import torch

    from l2s_mj.learning.evaluate import evaluate_checkpoint

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", nargs="+", required=True, help="held-out dataset folders")
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    args = parser.parse_args(argv)
    float32 = evaluate_checkpoint(args.checkpoint, args.data)["rows"]
    bfloat16 = evaluate_checkpoint(args.checkpoint, args.data, autocast_dtype=torch.bfloat16)["rows"]
    rows = []
    for row32, row16 in zip(float32, bfloat16, strict=True):
        rows.append({"dataset": row32["dataset"], "set": row32["name"], "samples": row32["samples"],
                     "spearman_float32": row32["spearman"], "spearman_bfloat16": row16["spearman"],
                     "difference": None if None in (row16["spearman"], row32["spearman"])
                     else abs(row16["spearman"] - row32["spearman"]),
                     "loss_float32": row32["loss"], "loss_bfloat16": row16["loss"]})
    largest = max((row["difference"] for row in rows if row["difference"] is not None), default=0.0)
    print(json.dumps({
        "what": "Spearman's rho of the checkpoint in float32 and bfloat16 (issue 16: must not move by more than 0.005)",
        "command": " ".join(["python eval/inference_dtype.py", *sys.argv[1:]]), "checkpoint": args.checkpoint,
        "rows": rows, "max_abs_difference": largest, "tolerance": RHO_TOLERANCE,
        "within_tolerance": largest <= RHO_TOLERANCE, "auto_resolves_to": resolve_inference_dtype("auto"),
        "cpu": cpu_with_flags(),
    }, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
