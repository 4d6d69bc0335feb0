"""Oracle dataset generation (paper section 4.5): oracle-driven episodes through the episode loop.

At each step t of an episode driven by the ``oracle`` utility (the paper; ``policy="learned"``
drives the episodes by a checkpoint instead, so that the samples come from the states that
policy visits, as in DAgger, while the labels stay the oracle's), for every collision-free neighbour
p of the current pose, a ``SampleRecorder`` observer stores the multi-scale input x(M_t, p) and
the oracle score s(M_t, p) = ObsSurf(M_t after measuring at p) - ObsSurf(M_t), measured with the
ground-truth ray source of the episode's utility context. Episodes are the unit of work and of
storage: episode i runs with its own seed, its samples land in one shard atomically, and a
restarted run skips the episodes its manifest (or shard folder) already holds. Episodes run in a
local process pool or as Ray tasks (``l2s_mj.executor``); both call ``generate_episode``, so the
same seeds give the same samples.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from l2s_mj.episode import MAX_IMAGE_SIDE, MAX_SEED, MAX_STEPS, EpisodeConfig, run_episode
from l2s_mj.episode.config import PLANNER_SETTINGS
from l2s_mj.errors import L2SError, check_float, check_int
from l2s_mj.executor import Executor, probe_ray_address
from l2s_mj.geometry import CameraSpec
from l2s_mj.io import file_sha256, output_dir, relative_path
from l2s_mj.learning.dataset import MANIFEST, SHARD_DIR, DatasetManifest, EpisodeSamples, shard_name, write_shard
from l2s_mj.mapping import (
    DEFAULT_RAY_BIN_DEG,
    MultiScaleConfig,
    SensorModel,
    multiscale_input,
    oracle_gains,
    resolve_ray_bin_statistic,
    surface_mask,
)
from l2s_mj.scenes import load_scene
from l2s_mj.starts import scene_fingerprint
from l2s_mj.utilities.learned import FLOAT32, resolve_inference_dtype
from l2s_mj.utilities.plugins import is_plugin_spec, resolve_utility

ORACLE = "oracle"
LEARNED = "learned"
POLICIES = (ORACLE, LEARNED)
MAX_SAMPLES = 10**12
MAX_EPISODE_INDEX = 999_999  # shard names carry six digits


def scene_identity(scene) -> dict:
    """What the split compares (name, generator, seed, size and the content fingerprint) and the
    versions of the libraries its collision hulls were built with (a dataset is continued only on
    the same build)."""
    options = scene.meta.get("options", {})
    size = options.get("size")
    return {"name": scene.name, "generator": options.get("generator"), "seed": scene.meta.get("seed"),
            "size": float(size) if size is not None else None, "fingerprint": scene_fingerprint(scene),
            "hull_libraries": scene.meta.get("hull_libraries")}


def checkpoint_sha256(path) -> str:
    """Hex digest of a policy checkpoint (its identity in the manifest)."""
    try:
        return file_sha256(path)
    except OSError as error:
        raise L2SError(f"datagen: checkpoint {path}: cannot read ({error.strerror})") from None


@dataclass
class DatagenConfig:
    """What a datagen run produces: ``samples`` samples (at least) from episodes of ``scene``."""

    scene: str
    samples: int
    steps: int = 200
    seed: int = 0
    camera: CameraSpec = field(default_factory=CameraSpec)
    utility_stride: int = 8
    max_episodes: int | None = None
    render_backend: str = "render"
    ray_bin_deg: float | None = None
    ray_bin_statistic: str | None = None
    policy: str = ORACLE
    checkpoint: str | None = None
    starts: str = "informative"  # start policy (l2s_mj.starts): each episode's seed draws its own start
    forward_shift: float = 0.0  # the input grid pushed forward by this fraction of its extent (authors: 3/8)
    planner: dict = field(default_factory=dict)  # EpisodeConfig planner settings that differ from the default
    inference_dtype: str = "auto"  # a learned policy's precision (l2s_mj.utilities.learned), resolved here

    def __post_init__(self):
        if isinstance(self.camera, dict):
            self.camera = CameraSpec(**self.camera)
        self._check_values()
        self._check_planner()
        if self.policy not in POLICIES:
            if not is_plugin_spec(self.policy):
                raise L2SError(f"datagen: unknown --policy {self.policy!r}; choose one of {', '.join(POLICIES)} "
                               "or a utility plugin")
            resolve_utility(self.policy)
        if self.policy == LEARNED and not self.checkpoint:
            raise L2SError("datagen: --policy learned needs --checkpoint")
        if self.policy == ORACLE and self.checkpoint:
            raise L2SError("datagen: --checkpoint is only used with --policy learned")

        try:
            self.inference_dtype = resolve_inference_dtype(self.inference_dtype)
        except L2SError as error:
            raise L2SError(f"datagen: --inference-dtype: {error}") from None
        if self.starts not in ("informative", "uniform"):
            raise L2SError(f"datagen: --starts must be informative or uniform, got {self.starts!r} (a manifest "
                           "holds too few starts for a dataset's episodes)")
        if self.ray_bin_deg is None:
            self.ray_bin_deg = DEFAULT_RAY_BIN_DEG

        self.ray_bin_statistic = resolve_ray_bin_statistic(self.ray_bin_statistic)

    def _check_values(self) -> None:
        """Types and ranges of the numbers (one L2SError line naming the option)."""
        self.samples = check_int(self.samples, "datagen: --samples", 1, MAX_SAMPLES)
        self.steps = check_int(self.steps, "datagen: --steps", 0, MAX_STEPS)
        self.seed = check_int(self.seed, "datagen: --seed", 0, MAX_SEED)
        self.utility_stride = check_int(self.utility_stride, "datagen: utility_stride", 1, MAX_IMAGE_SIDE)
        if self.max_episodes is not None:
            self.max_episodes = check_int(self.max_episodes, "datagen: --episodes", 1, MAX_EPISODE_INDEX)
        if self.ray_bin_deg is not None:
            self.ray_bin_deg = check_float(self.ray_bin_deg, "datagen: --ray-bin-deg", 0.0, 90.0, open_low=True)
        check_int(self.camera.width, "datagen: --width", 1, MAX_IMAGE_SIDE)
        check_int(self.camera.height, "datagen: --height", 1, MAX_IMAGE_SIDE)
        check_float(self.camera.hfov_deg, "datagen: --hfov", 0.0, 180.0, open_low=True)
        self.forward_shift = check_float(self.forward_shift, "datagen: --input-forward-shift", -1.0, 1.0)

    def _check_planner(self) -> None:
        """Planner settings: EpisodeConfig's names and checks (one L2SError line)."""
        unknown = sorted(set(self.planner) - set(PLANNER_SETTINGS))
        if unknown:
            raise L2SError(f"datagen: unknown planner setting {unknown[0]!r} (known: {', '.join(PLANNER_SETTINGS)})")
        if self.planner:
            EpisodeConfig(scene="default", utility=ORACLE, steps=0, **self.planner)

    def generator_settings(self, scene_name: str) -> dict:
        """The settings recorded in the manifest; a resumed run must match them."""
        return {
            "scene": scene_name,
            "steps": self.steps,
            "seed": self.seed,
            "camera": asdict(self.camera),
            "utility": self.policy,
            "utility_stride": self.utility_stride,
            "render_backend": self.render_backend,
            "starts": self.starts,
        } | ({"checkpoint_sha256": checkpoint_sha256(self.checkpoint)} if self.checkpoint else {}) \
            | ({"planner": dict(sorted(self.planner.items()))} if self.planner else {}) \
            | self._policy_precision()

    def _policy_precision(self) -> dict:
        """A learned policy's inference dtype when not float32 (float32 manifests keep their settings)."""
        return {"inference_dtype": self.inference_dtype} if self.policy == LEARNED and self.inference_dtype != FLOAT32 else {}


def datagen_command(manifest: DatasetManifest) -> str:
    """The ``l2s datagen`` command that regenerates the shards of ``manifest`` bit for bit (datagen
    is deterministic per seed, for any number of workers); it names the folder as ``manifest.root``."""
    generator, map_config = manifest.generator, manifest.map_config
    if not generator:
        raise L2SError(f"dataset {manifest.root}: its manifest records no generator settings")
    camera = generator["camera"]
    episodes = max((int(s["episode"]) for s in manifest.shards.values()), default=-1) + 1
    parts = ["l2s datagen", "--scene", str(generator["scene"]), "--samples", str(max(manifest.samples, 1)),
             "--episodes", str(max(episodes, 1)), "--steps", str(generator["steps"]), "--seed", str(generator["seed"]),
             "--width", str(camera["width"]), "--height", str(camera["height"]), "--hfov", f"{camera['hfov_deg']:g}",
             "--ray-bin-deg", f"{map_config['ray_bin_deg']:g}", "--ray-bin-statistic",
             str(map_config["ray_bin_statistic"]), "--starts", str(generator["starts"]),
             "--policy", str(generator["utility"])]
    shift = float(map_config["input_layout"].get("forward_shift", 0.0))
    parts += ["--input-forward-shift", f"{shift:g}"] if shift else []
    for name, value in generator.get("planner", {}).items():
        parts += [f"--{name.replace('_', '-')}", str(value)]
    if "checkpoint_sha256" in generator:
        parts += ["--checkpoint", f"CHECKPOINT_WITH_SHA256_{generator['checkpoint_sha256'][:16]}",
                  "--inference-dtype", str(generator.get("inference_dtype", "float32"))]
    return " ".join(parts + ["--out", relative_path(manifest.root)])


def episode_seed(base_seed: int, episode: int) -> int:
    """The seed of episode ``episode`` of a run with ``base_seed`` (31-bit, independent streams)."""
    return int(np.random.SeedSequence([int(base_seed), int(episode), 0x4C32]).generate_state(1)[0] >> 1)


def map_configuration(voxel_size: float, ray_bin_deg: float | None, ray_bin_statistic: str,
                      forward_shift: float = 0.0) -> dict:
    """The map configuration that datagen records in the manifest (and training in checkpoints)."""
    from l2s_mj.scorenet import multiscale_layout  # imports torch: only where a network runs

    multiscale = MultiScaleConfig(forward_shift=forward_shift)
    return {
        "voxel_size": float(voxel_size),
        "input_layout": multiscale_layout(multiscale, voxel_size),
        "sensor_model": _plain(asdict(SensorModel())),
        "ray_bin_deg": ray_bin_deg,
        "ray_bin_statistic": ray_bin_statistic,
    }


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


class SampleRecorder:
    """Episode observer: x(M_t, p) and s(M_t, p) for every collision-free neighbour p at every step."""

    def __init__(self, forward_shift: float = 0.0):
        self.multiscale = MultiScaleConfig(forward_shift=forward_shift)
        self.inputs: list[np.ndarray] = []
        self.targets: list[np.ndarray] = []
        self.steps: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []
        self.obs_surf: list[np.ndarray] = []

    def on_step(self, state) -> None:
        poses = np.asarray(state.neighbours, dtype=np.float64).reshape(-1, 6)
        if not len(poses):
            return
        mask = surface_mask(state.map, state.context["surface_flat"])
        ray_source = state.context["ray_source"]
        inputs = multiscale_input(state.map, poses, self.multiscale)
        gains = oracle_gains(state.map, mask, [ray_source(pose) for pose in poses])
        count = len(poses)
        self.inputs.append(inputs.numpy().astype(np.float16))
        self.targets.append(np.asarray(gains, dtype=np.float32))
        self.steps.append(np.full(count, state.t, dtype=np.int32))
        self.poses.append(poses.astype(np.float32))
        self.obs_surf.append(np.full(count, state.obs_surf, dtype=np.float32))

    def samples(self, scene: str, episode: int, seconds: float) -> EpisodeSamples:
        if not self.targets:
            forward, left, up = self.multiscale.size
            shape = (0, self.multiscale.channels, up, left, forward)
            return EpisodeSamples(scene, episode, np.zeros(shape, np.float16), np.zeros(0, np.float32),
                                  np.zeros(0, np.int32), np.zeros((0, 6), np.float32), np.zeros(0, np.float32),
                                  seconds)
        return EpisodeSamples(
            scene=scene,
            episode=episode,
            inputs=np.concatenate(self.inputs),
            targets=np.concatenate(self.targets),
            step=np.concatenate(self.steps),
            pose=np.concatenate(self.poses),
            obs_surf=np.concatenate(self.obs_surf),
            seconds=seconds,
        )


def generate_episode(config: DatagenConfig, episode: int) -> EpisodeSamples:
    """Run episode ``episode`` of ``config`` with its policy and return its oracle-labelled samples."""
    import torch  # torch loads in ~0.6 s: only where a network runs

    torch.set_num_threads(1)
    started = time.perf_counter()
    recorder = SampleRecorder(config.forward_shift)
    episode_config = EpisodeConfig(
        scene=config.scene,
        utility=config.policy,
        checkpoint=config.checkpoint,
        steps=config.steps,
        seed=episode_seed(config.seed, episode),
        camera=config.camera,
        utility_stride=config.utility_stride,
        render_backend=config.render_backend,
        ray_bin_deg=config.ray_bin_deg,
        ray_bin_statistic=config.ray_bin_statistic,
        starts=config.starts,
        inference_dtype=config.inference_dtype,
        **config.planner,
    )
    run_episode(episode_config, observer=recorder)
    return recorder.samples(load_scene(config.scene).name, episode, time.perf_counter() - started)


@dataclass
class DatagenResult:
    out: Path
    samples: int
    new_samples: int
    episodes: int
    new_episodes: int
    seconds: float
    samples_per_second: float
    samples_per_second_per_core: float
    bytes_per_sample: float
    cores: int


def run_datagen(config: DatagenConfig, out, workers: int | None = None, ray_address: str | None = None,
                progress: bool = True, force: bool = False) -> DatagenResult:
    """Generate (or continue) the dataset at ``out`` until it holds ``config.samples`` samples.

    ``out`` must be missing, empty or a dataset folder (``force``: any folder; its files are kept).
    """
    out = Path(out)
    probe_ray_address(ray_address, "datagen")
    scene = load_scene(config.scene)
    map_config = map_configuration(scene.voxel_size, config.ray_bin_deg, config.ray_bin_statistic,
                                   config.forward_shift)
    generator = config.generator_settings(scene.name)
    with output_dir(out, "datagen", force=force, files=(MANIFEST,), folders=(SHARD_DIR,)) as claim:
        claim.own_folder(SHARD_DIR)
        manifest = DatasetManifest.open_or_create(out, map_config, generator, scene=scene_identity(scene))
        return _generate(config, out, manifest, scene.name, workers, ray_address, progress)


def _generate(config: DatagenConfig, out: Path, manifest: DatasetManifest, scene_name: str, workers, ray_address,
              progress: bool) -> DatagenResult:
    finished = manifest.finished_episodes(scene_name)
    runner = Executor(generate_episode, workers or os.cpu_count() or 1, ray_address, label="datagen", config=config)
    cores = runner.slots
    start_samples = manifest.samples
    next_episode = 0
    started = time.perf_counter()
    new_samples = new_episodes = 0
    bar = tqdm(total=config.samples, initial=min(start_samples, config.samples), unit="sample",
               desc=f"datagen {scene_name}", disable=not progress, dynamic_ncols=True)

    def episodes_allowed() -> bool:
        return config.max_episodes is None or len(manifest.shards) + runner.busy() < config.max_episodes

    def expected_pending() -> float:
        per_episode = manifest.samples / len(manifest.shards) if manifest.shards else 9.0 * (config.steps + 1)
        return runner.busy() * per_episode

    try:
        while True:
            while (runner.busy() < cores and episodes_allowed()
                   and manifest.samples + expected_pending() < config.samples):
                while next_episode in finished:
                    next_episode += 1
                if next_episode > MAX_EPISODE_INDEX:
                    raise L2SError(f"datagen {out}: episode numbers are exhausted ({MAX_EPISODE_INDEX})")
                manifest.begin(shard_name(scene_name, next_episode))
                runner.submit(episode=next_episode)
                next_episode += 1
            if not runner.busy():
                break
            samples = runner.next_result()
            entry = write_shard(out, samples)
            manifest.add(entry, input_shape=samples.inputs.shape[1:])
            new_samples += len(samples)
            new_episodes += 1
            bar.update(min(len(samples), max(0, config.samples - bar.n)))
            rate = new_samples / max(time.perf_counter() - started, 1e-9)
            bar.set_postfix(episodes=len(manifest.shards), per_core=f"{rate / cores:.2f}/s")
    finally:
        bar.close()
        runner.close()
    seconds = time.perf_counter() - started
    rate = new_samples / seconds if seconds > 0 else 0.0
    result = DatagenResult(out, manifest.samples, new_samples, len(manifest.shards), new_episodes, seconds, rate,
                           rate / cores, manifest.bytes_per_sample(), cores)
    if progress:
        print(
            f"datagen: {result.samples} samples in {result.episodes} episodes at {out} "
            f"({result.new_samples} new in {seconds:.1f} s: {rate:.2f} samples/s, "
            f"{result.samples_per_second_per_core:.2f} samples/s per core on {cores} cores; "
            f"{result.bytes_per_sample:.0f} bytes per sample after compression)",
            file=sys.stderr,
        )
    return result
