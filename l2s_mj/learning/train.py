"""Training of the ScoreNet on sharded oracle datasets (the paper's section 5.1).

Adam (lr 1e-4, default betas), batch 128, loss = mean squared error on normalised targets +
lambda * ||theta||^2 over the conv and linear weights (lambda = 1e-4), an 80/20 split by episode,
early stopping on the validation loss. Streams batches from disk. ``bfloat16`` runs the forward
and backward passes under bfloat16 autocast (weights, optimiser state and the loss stay float32).
Outputs beside ``out`` (``model.pt``): the best checkpoint ``model.pt``, the resumable state
``model.last.pt``, the metrics log ``model.metrics.jsonl``, the loss plot ``model.loss.png`` and
``model.README.md`` (data, the datagen and train commands that regenerate the checkpoint, time,
hardware). A resumed run continues after its last finished epoch with the model, the optimiser
state and the torch RNG of that epoch's end; each epoch's batch order is a function of the seed and
the epoch, so an interrupted and resumed run equals an uninterrupted one.
"""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr
from tqdm import tqdm

import l2s_mj
from l2s_mj.errors import L2SError
from l2s_mj.executor import cpu_model
from l2s_mj.io import atomic_write_bytes, atomic_write_text, relative_path
from l2s_mj.learning.cities import EVALUATION_SCENES, check_training_datasets, cities_command, cities_run
from l2s_mj.learning.datagen import datagen_command
from l2s_mj.learning.dataset import ShardedDataset, episode_key
from l2s_mj.scorenet import CheckpointMeta, NetConfig, ScoreNet, load_checkpoint, load_tagged, save_checkpoint

STATE_FORMAT = "l2s-train-state"


@dataclass
class TrainConfig:
    """Optimisation settings; the defaults are the paper's."""

    lr: float = 1e-4
    batch_size: int = 128
    weight_reg: float = 1e-4
    max_epochs: int = 100
    patience: int = 5
    validation_fraction: float = 0.2
    seed: int = 0
    device: str = "cpu"
    buffer_samples: int = 8192
    bfloat16: bool = False
    init_checkpoint: str | None = None
    allow_evaluation_scenes: bool = False  # else datasets of learning.cities.EVALUATION_SCENES are refused
    net: NetConfig = field(default_factory=NetConfig)

    def to_dict(self) -> dict:
        data = {k: v for k, v in self.__dict__.items() if k != "net"}
        data["net"] = self.net.to_dict()
        return data


@dataclass
class TrainResult:
    checkpoint: Path
    epochs: int
    best_epoch: int
    best_val_loss: float
    history: list[dict]
    stopped_early: bool


def code_version() -> str:
    """Package version plus the git commit of the source tree when there is one."""
    version = l2s_mj.__version__
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{version}+{commit}" if commit else version


def weight_penalty(model: ScoreNet) -> torch.Tensor:
    """||theta||^2 over the conv and linear weights (biases and BatchNorm excluded)."""
    weights = [m.weight for m in model.modules() if isinstance(m, (torch.nn.Conv3d, torch.nn.Linear))]
    return sum((w * w).sum() for w in weights)


def layout_from_map_config(map_config: dict) -> dict:
    """The checkpoint input layout that datagen recorded in the dataset's map configuration."""
    if "input_layout" not in map_config:
        raise L2SError("dataset: map configuration lacks 'input_layout'")
    return dict(map_config["input_layout"])


def train(data_dirs, out, config: TrainConfig = TrainConfig(), resume: bool = True, progress: bool = True) -> TrainResult:
    """Train a ScoreNet on ``data_dirs``; write the best checkpoint to ``out`` (resuming when possible)."""
    out = Path(out)
    paths = train_output_paths(out)
    dataset = ShardedDataset(data_dirs)
    if not config.allow_evaluation_scenes:
        check_training_datasets(dataset.manifests)
    train_set, val_set = dataset.split(config.validation_fraction, config.seed)
    if not len(train_set) or not len(val_set):
        raise L2SError(
            f"train: no dataset folder holds the 2 episodes a train/validation split by episode needs "
            f"(each folder is split on its own; {len(dataset.shards)} episodes in {len(dataset.manifests)} folders)"
        )
    if dataset.input_shape and tuple(dataset.input_shape) != config.net.input_shape:
        raise L2SError(f"train: dataset inputs are {list(dataset.input_shape)}, network expects {list(config.net.input_shape)}")
    device = torch.device(config.device)
    torch.manual_seed(config.seed)
    model = ScoreNet(config.net).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    targets = train_set.targets()
    std = float(targets.std())
    meta = CheckpointMeta(
        net=config.net,
        target_mean=float(targets.mean()),
        target_std=std if std > 1e-12 else 1.0,
        input_layout=layout_from_map_config(dataset.map_config),
        manifest_hash=dataset.content_hash(),
        code_version=code_version(),
        extra={
            "dataset_hashes": [m.content_hash() for m in dataset.manifests],
            "validation_episodes": {
                manifest.content_hash(): sorted(episode_key(s.scene, s.episode) for s in val_set.shards
                                                if s.dataset == str(manifest.root))
                for manifest in dataset.manifests},
            "train_samples": len(train_set),
            "validation_samples": len(val_set),
            "train_config": config.to_dict(),
            "map_config": dataset.map_config,
            "evaluation_split": {"scenes": list(EVALUATION_SCENES), "enforced": not config.allow_evaluation_scenes},
        },
    )
    history: list[dict] = []
    best_val, best_epoch, bad_epochs, start_epoch = math.inf, -1, 0, 0
    resuming = resume and paths["state"].is_file()
    if config.init_checkpoint and not resuming:
        _initialise_from(model, meta, config)
    if resuming:
        state = _load_state(paths["state"], meta, config)
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        history, best_val, best_epoch = state["history"], state["best_val"], state["best_epoch"]
        bad_epochs, start_epoch = state["bad_epochs"], state["epoch"] + 1
        torch.set_rng_state(state["torch_rng"])
        if progress:
            print(f"train: resuming from {paths['state']} after epoch {state['epoch']}")
    stopped_early = bad_epochs >= config.patience
    epoch = start_epoch - 1
    for epoch in range(start_epoch, config.max_epochs):
        if stopped_early:
            break
        started = time.perf_counter()
        train_loss, train_mse = _train_epoch(model, optimiser, train_set, meta, config, epoch, device, progress)
        val = _validate(model, val_set, meta, config, device)
        improved = val["loss"] < best_val
        if improved:
            best_val, best_epoch, bad_epochs = val["loss"], epoch, 0
            meta.extra["best_epoch"] = epoch
            save_checkpoint(out, model, meta)
        else:
            bad_epochs += 1
        history.append(
            {
                "epoch": epoch,
                "train_loss": train_loss,
                "train_mse": train_mse,
                "val_loss": val["loss"],
                "val_mse": val["mse"],
                "val_spearman": val["spearman"],
                "best": improved,
                "seconds": time.perf_counter() - started,
            }
        )
        _save_state(paths["state"], model, optimiser, meta, config, epoch, history, best_val, best_epoch, bad_epochs)
        atomic_write_text(paths["metrics"], "".join(json.dumps(row) + "\n" for row in history))
        _plot(history, paths["plot"])
        atomic_write_text(paths["readme"], checkpoint_readme(out, dataset, config, history, best_epoch))
        if progress:
            print(
                f"epoch {epoch}: train loss {train_loss:.4f}, val loss {val['loss']:.4f}, "
                f"val rho {val['spearman']:.4f}{' (best)' if improved else ''}"
            )
        stopped_early = bad_epochs >= config.patience
    return TrainResult(out, epoch + 1, best_epoch, best_val, history, stopped_early)


def train_command(data_dirs, out, config: TrainConfig) -> str:
    """The ``l2s train`` command of ``config`` (the network flags are the CLI's: blocks, units, features)."""
    parts = ["l2s train", "--data", *map(relative_path, data_dirs), "--out", relative_path(out), "--epochs", str(config.max_epochs),
             "--patience", str(config.patience), "--lr", f"{config.lr:g}", "--batch-size", str(config.batch_size),
             "--weight-reg", f"{config.weight_reg:g}", "--seed", str(config.seed), "--device", config.device,
             "--threads", str(torch.get_num_threads()), "--blocks", str(config.net.blocks), "--units",
             str(config.net.units), "--features", str(config.net.features)]
    parts += ["--precision", "bfloat16" if config.bfloat16 else "float32"]
    parts += ["--init", relative_path(config.init_checkpoint)] if config.init_checkpoint else []
    parts += ["--allow-evaluation-scenes"] if config.allow_evaluation_scenes else []
    return " ".join(parts)


def hardware() -> str:
    """CPU model and cores, the torch device's name, torch version and threads."""
    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""
    return f"{cpu_model()} ({os.cpu_count()} cores){gpu}; torch {torch.__version__}, {torch.get_num_threads()} threads"


def checkpoint_readme(out: Path, dataset: ShardedDataset, config: TrainConfig, history: list[dict],
                      best_epoch: int) -> str:
    """The README beside a checkpoint: what it learned from, the commands that regenerate it, time, hardware."""
    best = next((row for row in history if row["epoch"] == best_epoch), None)
    lines = [f"# Checkpoint {out.name}", "",
             f"- Best epoch {best_epoch}" + (f": validation loss {best['val_loss']:.4f}, Spearman rho "
                                             f"{best['val_spearman']:.4f}" if best else ""),
             f"- Epochs run: {len(history)}, {sum(row['seconds'] for row in history) / 60:.1f} minutes of training",
             f"- Hardware: {hardware()}", f"- Code: {code_version()}",
             f"- Data: {len(dataset)} samples in {len(dataset.shards)} episodes from {len(dataset.manifests)} "
             "folder(s), split by episode per folder (paths relative to the folder training ran in)", "",
             "## Data", "", "| folder | scene | episodes | samples | content hash |", "| --- | --- | --- | --- | --- |"]
    for manifest in dataset.manifests:
        lines.append(f"| {relative_path(manifest.root)} | {manifest.generator.get('scene', '?')} | {len(manifest.shards)} | "
                     f"{manifest.samples} | {manifest.content_hash()[:16]} |")
    lines += ["", "## Regenerate it", "",
              "Datagen is deterministic per seed for any number of workers (the shard hashes in each "
              "manifest come back equal); training is bit for bit on the same code, torch version, "
              "device and thread count.", "", "```bash"]
    runs = []
    for manifest in dataset.manifests:
        run = cities_run(manifest.root)
        if run is not None:
            runs += [] if run in runs else [run]
            continue
        lines.append(datagen_command(manifest) if manifest.generator
                     else f"# {relative_path(manifest.root)}: no generator recorded")
    lines += [cities_command(run) for run in runs]
    lines += [train_command([m.root for m in dataset.manifests], out, config), "```", ""]
    return "\n".join(lines)


def _initialise_from(model: ScoreNet, meta: CheckpointMeta, config: TrainConfig) -> None:
    """Fine-tuning: start from a checkpoint's weights and keep its target normalisation."""
    start, start_meta = load_checkpoint(config.init_checkpoint)
    if start_meta.net != config.net:
        raise L2SError(f"train: --init {config.init_checkpoint} is a {start_meta.net} network, "
                       f"not the requested {config.net}")
    if start_meta.input_layout and start_meta.input_layout != meta.input_layout:
        raise L2SError(f"train: --init {config.init_checkpoint} was trained on another map input layout")
    model.load_state_dict(start.state_dict())
    meta.target_mean, meta.target_std = start_meta.target_mean, start_meta.target_std
    meta.extra["init_checkpoint"] = {"path": str(config.init_checkpoint),
                                     "manifest_hash": start_meta.manifest_hash,
                                     "best_epoch": start_meta.extra.get("best_epoch")}


def train_output_paths(out) -> dict[str, Path]:
    """The files ``l2s train`` writes beside its checkpoint ``out``."""
    stem = Path(out).with_suffix("")
    return {
        "state": stem.with_name(stem.name + ".last.pt"),
        "metrics": stem.with_name(stem.name + ".metrics.jsonl"),
        "plot": stem.with_name(stem.name + ".loss.png"),
        "readme": stem.with_name(stem.name + ".README.md"),
    }


def _train_epoch(model, optimiser, train_set, meta, config, epoch, device, progress) -> tuple[float, float]:
    model.train()
    total_loss = total_mse = 0.0
    batches = 0
    steps = math.ceil(len(train_set) / config.batch_size)
    stream = train_set.batches(config.batch_size, shuffle=True, seed=config.seed * 100003 + epoch,
                               buffer_samples=config.buffer_samples)
    bar = tqdm(stream, total=steps, desc=f"epoch {epoch}", unit="batch", disable=not progress, leave=False)
    for batch in bar:
        inputs = torch.from_numpy(batch["inputs"]).to(device)
        targets = torch.from_numpy(meta.normalise(batch["targets"]).astype(np.float32)).to(device)
        if len(targets) < 2:
            continue
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.bfloat16):
            predictions = model(inputs)
        mse = torch.mean((predictions.float() - targets) ** 2)
        loss = mse + config.weight_reg * weight_penalty(model)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        total_loss += float(loss.detach())
        total_mse += float(mse.detach())
        batches += 1
        bar.set_postfix(loss=f"{total_loss / batches:.4f}")
    return total_loss / max(batches, 1), total_mse / max(batches, 1)


@torch.no_grad()
def _validate(model, subset, meta, config, device) -> dict:
    model.eval()
    predictions, targets = [], []
    for batch in subset.batches(max(config.batch_size, 512), shuffle=False, buffer_samples=config.buffer_samples):
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.bfloat16):
            output = model(torch.from_numpy(batch["inputs"]).to(device))
        predictions.append(output.float().cpu().numpy())
        targets.append(meta.normalise(batch["targets"]).astype(np.float32))
    prediction, target = np.concatenate(predictions), np.concatenate(targets)
    mse = float(np.mean((prediction - target) ** 2))
    rho = float(spearmanr(prediction, target).statistic) if len(target) > 1 else float("nan")
    return {"mse": mse, "loss": mse + config.weight_reg * float(weight_penalty(model)), "spearman": rho}


def _save_state(path, model, optimiser, meta, config, epoch, history, best_val, best_epoch, bad_epochs) -> None:
    buffer = io.BytesIO()
    torch.save(
        {
            "format": STATE_FORMAT,
            "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "optimiser": optimiser.state_dict(),
            "meta": meta.to_dict(),
            "train_config": config.to_dict(),
            "epoch": epoch,
            "history": history,
            "best_val": best_val,
            "best_epoch": best_epoch,
            "bad_epochs": bad_epochs,
            "torch_rng": torch.get_rng_state(),
        },
        buffer,
    )
    atomic_write_bytes(path, buffer.getvalue())


def _load_state(path: Path, meta: CheckpointMeta, config: TrainConfig) -> dict:
    state = load_tagged(path, STATE_FORMAT, f"train: resume state {path}", "a training state file",
                        "; delete it to start over")
    saved = state["meta"]
    if saved["manifest_hash"] != meta.manifest_hash:
        raise L2SError(f"train: {path} was trained on another dataset (manifest hash differs); use --fresh")
    if saved["net"] != meta.net.to_dict():
        raise L2SError(f"train: {path} has another network configuration; use --fresh")
    meta.target_mean, meta.target_std = saved["target_mean"], saved["target_std"]
    meta.extra["best_epoch"] = saved["extra"].get("best_epoch", -1)
    return state


def _plot(history: list[dict], path: Path) -> None:
    import matplotlib  # matplotlib: only when a plot is drawn

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt  # after use("Agg"): no display needed

    epochs = [row["epoch"] for row in history]
    figure, axis = plt.subplots(figsize=(6, 4))
    axis.plot(epochs, [row["train_loss"] for row in history], label="train loss")
    axis.plot(epochs, [row["val_loss"] for row in history], label="validation loss")
    axis.set_xlabel("epoch")
    axis.set_ylabel("loss (normalised MSE + L2)")
    axis.legend()
    axis.grid(alpha=0.3)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    atomic_write_bytes(path, buffer.getvalue())
