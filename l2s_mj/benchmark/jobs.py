"""Benchmark jobs: one episode of one utility on one scene from one start pose, under one noise case."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import l2s_mj
from l2s_mj.benchmark.config import DEFAULT_VARIANT, BenchConfig
from l2s_mj.benchmark.digests import (
    KEY_VERSION,
    checkpoint_digest,
    manifest_digest,
    scene_digest,
    scene_voxel_size,
    utility_provenance,
)
from l2s_mj.episode import EpisodeConfig
from l2s_mj.sensor.noises import NOISE_FREE
from l2s_mj.starts import MANIFEST
from l2s_mj.utilities.registry import UTILITIES

EPISODES_DIR = "episodes"
RERUN_FILE = "run.rrd"


@dataclass(frozen=True)
class EpisodeJob:
    scene: str
    utility: str
    start_index: int
    noise: str = NOISE_FREE
    variant: str = DEFAULT_VARIANT  # "planner/motion"

    @property
    def label(self) -> str:
        label = self.utility if self.noise == NOISE_FREE else f"{self.utility}.{self.noise}"
        return label if self.variant == DEFAULT_VARIANT else f"{label}@{self.variant.replace('/', '-')}"

    def folder(self, out_dir: Path) -> Path:
        return Path(out_dir) / EPISODES_DIR / Path(self.scene).name / self.label / str(self.start_index)

    def episode_config(self, config: BenchConfig, out_dir: Path | None = None) -> EpisodeConfig:
        """This job's episode: the config's episode settings, the job's fields, its rerun log in ``out_dir``."""
        rerun = str(self.folder(out_dir) / RERUN_FILE) if config.rerun and out_dir is not None else None
        return config.episode_config(self.scene, self.utility, self.start_index, self.noise, self.variant, rerun)

    def key(self, config: BenchConfig) -> str:
        """Digest of everything that changes this episode's result, a finished job with it is reused: the
        episode's resolved number settings (a checkpoint by content) and the digests of what it reads."""
        settings = self.episode_config(config).number_settings()
        if "checkpoint" in settings:
            settings["checkpoint"] = checkpoint_digest(settings["checkpoint"])
        digests = {"scene_xml_sha256": scene_digest(self.scene), "voxel_size": scene_voxel_size(self.scene)}
        if settings["starts"] == MANIFEST:
            digests["start_manifest_sha256"] = manifest_digest(self.scene)
        if self.utility not in UTILITIES:  # a plugin: a change to its module file reruns its episodes
            digests["utility_module_sha256"] = utility_provenance(self.utility)["module_sha256"]
        payload = {"key_version": KEY_VERSION, "package": l2s_mj.__version__, "settings": settings, "digests": digests}
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def key_inputs(config: BenchConfig) -> dict:
    """What the config's job keys hash besides their settings, recorded in results.json so that
    ``l2s bench --add`` can say which input moved: the key version, the l2s_mj version, each scene's
    ``scene.xml`` and start-manifest digests and voxel size, and the checkpoint's digest."""
    reads_checkpoint = any("checkpoint" in config.episode_config(config.scenes[0], utility).number_settings()
                           for utility in config.utilities)
    return {
        "key_version": KEY_VERSION,
        "version": l2s_mj.__version__,
        "scenes": {scene: {"scene_xml_sha256": scene_digest(scene), "start_manifest_sha256": manifest_digest(scene),
                           "voxel_size": scene_voxel_size(scene)} for scene in config.scenes},
        "checkpoint_sha256": checkpoint_digest(config.settings.checkpoint) if reads_checkpoint else None,
    }


def plan_jobs(config: BenchConfig) -> list[EpisodeJob]:
    """Every episode of the config: all utilities noise-free, then the noise cases (from the first
    ``noise_episodes`` starts), then the planner variants (from the first ``variant_episodes``)."""
    noise_episodes = config.episodes if config.noise_episodes is None else config.noise_episodes
    variant_episodes = config.episodes if config.variant_episodes is None else config.variant_episodes
    jobs = []
    for scene in config.scenes:
        for start in range(config.episodes):
            jobs += [EpisodeJob(scene, utility, start) for utility in config.utilities]
            if start < variant_episodes:
                jobs += [EpisodeJob(scene, utility, start, variant=variant)
                         for variant in config.variants for utility in config.variant_runs]
            if start >= noise_episodes:
                continue
            jobs += [
                EpisodeJob(scene, utility, start, noise)
                for noise in config.noise_levels
                for utility in config.noise_utilities
            ]
    return jobs
