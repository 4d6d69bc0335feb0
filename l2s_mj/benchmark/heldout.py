"""The benchmark's Table 1: held-out datasets of the benchmark scenes and the checkpoint's Spearman's rho on them.

With ``spearman_episodes > 0`` (and ``learned`` among the utilities) the benchmark runs the
learning room's datagen on every scene, ``spearman_episodes`` oracle-driven episodes of the
config's length and camera from seed ``spearman_seed`` (the shipped checkpoint's training set
uses seed 0), into ``<out>/heldout/<scene>-<settings hash>/``. Datagen is resumable, so a rerun
finds the finished episodes on disk; a changed setting gets a new folder. ``table_1`` then evaluates
the learned checkpoint on ``spearman_data`` and these sets, in the run's inference dtype.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from l2s_mj.benchmark.config import BenchConfig
from l2s_mj.learning.datagen import DatagenConfig, run_datagen
from l2s_mj.planning import NEIGHBOUR_NAMES
from l2s_mj.utilities.learned import BFLOAT16, DEFAULT_CHECKPOINT
from l2s_mj.utilities.registry import LEARNED

HELDOUT_DIR = "heldout"


def heldout_folder(config: BenchConfig, scene: str, out_dir: Path) -> Path:
    """Where the held-out set of ``scene`` under ``config``'s settings lives."""
    camera = config.settings.camera
    settings = {"scene": scene, "episodes": config.spearman_episodes, "seed": config.spearman_seed,
                "steps": config.settings.steps, "camera": [camera.width, camera.height, camera.hfov_deg],
                "starts": DatagenConfig.starts}
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]
    return Path(out_dir) / HELDOUT_DIR / f"{Path(scene).name}-{digest}"


def generate_heldout(config: BenchConfig, out_dir: Path, workers: int = 1, ray_address: str | None = None,
                     progress: bool = True) -> list[Path]:
    """The held-out dataset folders of the config's scenes, generating what is missing."""
    if config.spearman_episodes < 1 or LEARNED not in config.utilities:
        return []

    folders = []
    for scene in config.scenes:
        folder = heldout_folder(config, scene, out_dir)
        steps = config.settings.steps
        most_samples = config.spearman_episodes * len(NEIGHBOUR_NAMES) * (steps + 1)
        datagen = DatagenConfig(scene=scene, samples=most_samples, steps=steps, seed=config.spearman_seed,
                                camera=config.settings.camera, max_episodes=config.spearman_episodes)
        run_datagen(datagen, folder, workers=workers, ray_address=ray_address, progress=progress)
        folders.append(folder)
    return folders


def table_1(config: BenchConfig, out_dir: Path, workers: int = 1, ray_address: str | None = None,
            progress: bool = True) -> list[dict]:
    """The rows of Table 1 (the learned checkpoint's Spearman's rho per dataset with samples): the
    held-out sets generated first, then ``spearman_data`` and they evaluated in the run's inference dtype."""
    datasets = list(config.spearman_data) + [str(folder) for folder in generate_heldout(
        config, out_dir, workers=workers, ray_address=ray_address, progress=progress)]
    if not datasets:
        return []
    import torch  # torch loads in ~0.6 s: only where a network runs

    from l2s_mj.learning.evaluate import evaluate_checkpoint  # imports torch: only where a network runs

    settings = config.settings
    dtype = torch.bfloat16 if settings.inference_dtype == BFLOAT16 else None
    result = evaluate_checkpoint(settings.checkpoint or DEFAULT_CHECKPOINT, datasets, autocast_dtype=dtype)
    return [row for row in result["rows"] if row["samples"]]
