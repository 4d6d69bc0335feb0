"""Evaluation of a checkpoint on datasets: Spearman's rho and the paper's loss (Table 1), and what
the planner feels: within-step Spearman and top-1 regret (``learning.ranking``).

A dataset the checkpoint was trained on (its manifest hash is in the checkpoint) is reported as two
rows, its training split and its held-out episodes; any other dataset as one row per scene.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from l2s_mj.errors import L2SError
from l2s_mj.io import atomic_write_text, output_file
from l2s_mj.learning.dataset import ShardedDataset, ShardSubset, episode_key
from l2s_mj.learning.ranking import step_groups, within_step_metrics
from l2s_mj.learning.train import layout_from_map_config, weight_penalty
from l2s_mj.scorenet import CheckpointMeta, ScoreNet, check_input_layout, load_checkpoint


@torch.no_grad()
def predict(model: ScoreNet, meta: CheckpointMeta, subset: ShardSubset, batch_size: int = 512,
            device="cpu", autocast_dtype: torch.dtype | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(predicted scores, oracle scores, step-group ids) in oracle-score units for every sample of ``subset``."""
    model = model.to(device).folded()
    device_type = torch.device(device).type
    predictions, targets, keys = [], [], []
    for batch in subset.batches(batch_size, shuffle=False):
        inputs = torch.from_numpy(batch["inputs"]).to(device)
        with torch.autocast(device_type, dtype=autocast_dtype or torch.bfloat16, enabled=autocast_dtype is not None):
            output = model(inputs)
        predictions.append(meta.denormalise(output.float().cpu().numpy().astype(np.float64)))
        targets.append(batch["targets"].astype(np.float64))
        keys.append((batch["scene"], batch["episode"], batch["step"]))
    scene, episode, step = (np.concatenate(part) for part in zip(*keys))
    return np.concatenate(predictions), np.concatenate(targets), step_groups(scene, episode, step)


def score_metrics(prediction: np.ndarray, target: np.ndarray, meta: CheckpointMeta, penalty: float,
                  groups: np.ndarray | None = None) -> dict:
    """Spearman's rho and the paper's loss (normalised MSE + lambda ||theta||^2) of one dataset, and
    with ``groups`` (step-group ids) the within-step Spearman and top-1 regret.

    rho is None (undefined) when the oracle scores are all equal, e.g. episodes that never come
    within sensor range of a surface; ``constant_targets`` says so.
    """
    mse = float(np.mean((meta.normalise(prediction) - meta.normalise(target)) ** 2))
    constant = len(target) < 2 or bool(np.all(target == target[0]))
    rho = None if constant else float(spearmanr(prediction, target).statistic)
    ranking = within_step_metrics(prediction, target, groups) if groups is not None else {}
    return {"spearman": rho, "constant_targets": constant, "mse": mse, "loss": mse + penalty,
            "samples": int(len(target)), **ranking}


def evaluate_checkpoint(checkpoint, data_dirs, device="cpu", batch_size: int = 512,
                        autocast_dtype: torch.dtype | None = None) -> dict:
    """Rows of Table 1 for ``checkpoint`` on each dataset folder in ``data_dirs``."""
    model, meta = load_checkpoint(checkpoint, device=device)
    weight_reg = float(meta.extra.get("train_config", {}).get("weight_reg", 1e-4))
    with torch.no_grad():
        penalty = weight_reg * float(weight_penalty(model))
    trained_on = set(meta.extra.get("dataset_hashes", []))
    validation = meta.extra.get("validation_episodes", [])
    rows = []
    for root in data_dirs:
        dataset = ShardedDataset([root])
        check_input_layout(meta, layout_from_map_config(dataset.map_config))
        held_out = set(validation.get(dataset.content_hash(), []) if isinstance(validation, dict) else validation)
        for name, subset in _row_subsets(dataset, trained_on, held_out):
            prediction, target, groups = predict(model, meta, subset, batch_size, device, autocast_dtype)
            rows.append({"dataset": str(root), "name": name,
                         **score_metrics(prediction, target, meta, penalty, groups)})
    return {"checkpoint": str(checkpoint), "manifest_hash": meta.manifest_hash, "code_version": meta.code_version,
            "inference_dtype": str(autocast_dtype or torch.float32).removeprefix("torch."), "rows": rows}


def _row_subsets(dataset: ShardedDataset, trained_on: set, held_out: set):
    if dataset.content_hash() in trained_on:
        keys = [episode_key(s.scene, s.episode) for s in dataset.shards]
        scene = dataset.shards[0].scene
        train = [i for i, k in enumerate(keys) if k not in held_out]
        test = [i for i, k in enumerate(keys) if k in held_out]
        for name, indices in ((f"{scene} train", train), (f"{scene} test", test)):
            if indices:
                yield name, ShardSubset(dataset, indices)
        return
    by_scene: dict[str, list[int]] = {}
    for index, shard in enumerate(dataset.shards):
        by_scene.setdefault(shard.scene, []).append(index)
    for scene, indices in sorted(by_scene.items()):
        yield scene, ShardSubset(dataset, indices)


def _rho_cell(row: dict) -> str:
    return "undefined (all oracle scores equal)" if row["spearman"] is None else f"{row['spearman']:.3f}"


def markdown_table(result: dict) -> str:
    """A table like the paper's Table 1: one column per dataset row, rows rho and loss."""
    rows = [r for r in result["rows"] if r["samples"]]
    if not rows:
        raise L2SError("eval-model: no samples to tabulate")
    header = "| | " + " | ".join(r["name"] for r in rows) + " |"
    rule = "| --- |" + " --- |" * len(rows)
    rho = "| Spearman's rho | " + " | ".join(_rho_cell(r) for r in rows) + " |"
    loss = "| Loss value | " + " | ".join(f"{r['loss']:.3f}" for r in rows) + " |"
    within = "| Within-step rho | " + " | ".join(_optional(r.get("within_step_spearman")) for r in rows) + " |"
    regret = "| Top-1 regret | " + " | ".join(_optional(r.get("top1_regret")) for r in rows) + " |"
    samples = "| Samples | " + " | ".join(str(r["samples"]) for r in rows) + " |"
    return "\n".join([header, rule, rho, loss, within, regret, samples]) + "\n"


def _optional(value) -> str:
    return "-" if value is None else f"{value:.3f}"


def check_report_paths(json_path=None, markdown_path=None, force: bool = False) -> None:
    """Refuse report paths that cannot be written, or that hold files an earlier eval-model did not
    write (unless ``force``), before any work is done."""
    if json_path and markdown_path and Path(json_path).resolve() == Path(markdown_path).resolve():
        raise L2SError(f"eval-model: --json and --markdown name the same file {json_path}")
    if json_path:
        output_file(json_path, "eval-model: --json", "eval-model", force)
    if markdown_path:
        output_file(markdown_path, "eval-model: --markdown", "eval-model", force)


def write_report(result: dict, json_path=None, markdown_path=None) -> None:
    if json_path:
        atomic_write_text(Path(json_path), json.dumps(result, indent=1) + "\n")
    if markdown_path:
        atomic_write_text(Path(markdown_path), markdown_table(result))
