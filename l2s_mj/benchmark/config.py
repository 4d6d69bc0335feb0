"""Benchmark configs: TOML files, by name from the package's ``l2s_mj/benchmark/configs/`` or by path."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from l2s_mj.benchmark.digests import KEY_VERSION, checkpoint_digest
from l2s_mj.episode import MAX_SEED, EpisodeConfig
from l2s_mj.errors import L2SError, check_bool, check_int, check_str
from l2s_mj.io import read_toml
from l2s_mj.planning import MOTION_MODES, planner_class
from l2s_mj.scenes import resolve_scene
from l2s_mj.sensor.noises import NOISE_FREE, NOISES
from l2s_mj.utilities import UTILITIES
from l2s_mj.utilities.plugins import is_plugin_spec, known_names, resolve_utility
from l2s_mj.utilities.registry import ORACLE

CONFIG_DIR = Path(__file__).resolve().parent / "configs"  # package data: the named configs
DEFAULT_VARIANT = "greedy/teleport"


@dataclass(frozen=True)
class BenchConfig:
    """One benchmark: which scenes, utilities, episodes and noise cases, and the episode settings.

    ``episode`` holds overrides of ``EpisodeConfig``'s defaults (the TOML's ``[episode]`` table,
    the camera as a nested table), every setting declared once, there; each job fills in its own
    scene, utility, start, noise case and planner variant (``episode_config``). ``resolved`` gives
    the config whose ``episode`` holds every setting an episode reads, resolved on this machine.
    """

    name: str
    scenes: tuple[str, ...]
    utilities: tuple[str, ...]
    episodes: int = 2
    episode: dict = field(default_factory=dict)
    noise_levels: tuple[str, ...] = ()
    noise_utilities: tuple[str, ...] = ()
    noise_episodes: int | None = None  # noise cases run from the first this many starts (None: all)
    spearman_data: tuple[str, ...] = field(default=())
    spearman_episodes: int = 0
    spearman_seed: int = 100
    rerun: bool = True
    variants: tuple[str, ...] = ()  # more "planner/motion" runs beside the paper's greedy/teleport
    variant_utilities: tuple[str, ...] = ()  # the utilities the variants run (empty: all)
    variant_episodes: int | None = None  # variants run from the first this many starts (None: all)

    @property
    def variant_runs(self) -> tuple[str, ...]:
        """The utilities the variants run."""
        return self.variant_utilities or self.utilities

    def episode_config(self, scene: str, utility: str, start_index: int = 0, noise: str = NOISE_FREE,
                       variant: str = DEFAULT_VARIANT, rerun_path: str | None = None) -> EpisodeConfig:
        """The episode of one job: the config's episode settings and the job's own fields."""
        planner, motion = split_variant(variant)
        return EpisodeConfig(**self.episode, scene=scene, utility=utility, start_index=start_index, noise=noise,
                             planner=planner, motion=motion, rerun_path=rerun_path)

    @property
    def settings(self) -> EpisodeConfig:
        """The episode settings every job shares (steps, seed, camera, ...), as the first job's episode."""
        return self.episode_config(self.scenes[0], self.utilities[0])

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def config_names() -> list[str]:
    return sorted(path.stem for path in CONFIG_DIR.glob("*.toml"))


def _resolve(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise L2SError(f"config {name_or_path}: no such file")
        return path
    candidate = CONFIG_DIR / f"{name_or_path}.toml"
    if not candidate.is_file():
        raise L2SError(f"config {name_or_path}: unknown config (known: {', '.join(config_names())})")
    return candidate


def load_config(name_or_path: str, episodes: int | None = None, **episode_overrides) -> BenchConfig:
    """Read and validate a config; ``episodes`` and the ``EpisodeConfig`` fields in
    ``episode_overrides`` replace the config's (None values are ignored)."""
    path = _resolve(name_or_path)
    raw = read_toml(path, f"config {path}", "a bench config is TOML, see l2s_mj/benchmark/configs/quick.toml")
    if episodes is not None:
        raw["episodes"] = episodes
    given = {key: value for key, value in episode_overrides.items() if value is not None}
    if given:
        if not isinstance(raw.get(EPISODE_TABLE, {}), dict):
            raise L2SError(f"config {path}: {EPISODE_TABLE} must be a table")
        raw[EPISODE_TABLE] = {**raw.get(EPISODE_TABLE, {}), **given}
    return parse_config(raw, source=str(path))


LIST_KEYS = ("scenes", "utilities", "noise_levels", "noise_utilities", "spearman_data", "variants", "variant_utilities")
MAX_EPISODES = 10_000
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
EPISODE_TABLE = "episode"
# EpisodeConfig's fields that each job sets: a config's [episode] table cannot
JOB_FIELDS = ("scene", "utility", "start_index", "noise", "planner", "motion", "rerun_path")


def _check_value(key: str, value, what: str):
    """One config value, type- and range-checked (the episode table: by ``_check_episode``)."""
    if key == "name":
        check_str(value, what)
        if not NAME_PATTERN.match(value):
            raise L2SError(f"{what} must be letters, digits, '_', '-' or '.' (at most 100), got {value!r}")
        return value
    if key in LIST_KEYS:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) and v for v in value):
            raise L2SError(f"{what} must be a list of strings, got {value!r}"[:200])
        if key in ("scenes", "utilities") and not value:
            raise L2SError(f"{what} must not be empty")
        return tuple(check_str(v, what) for v in value)
    bounds = {"episodes": (1, MAX_EPISODES), "noise_episodes": (1, MAX_EPISODES),
              "spearman_episodes": (0, MAX_EPISODES), "spearman_seed": (0, MAX_SEED),
              "variant_episodes": (1, MAX_EPISODES)}
    if key in bounds:
        return check_int(value, what, *bounds[key])
    if key == "rerun":
        return check_bool(value, what)
    if key == EPISODE_TABLE:
        if not isinstance(value, dict):
            raise L2SError(f"{what} must be a table of EpisodeConfig settings, got {value!r}"[:200])
        known = [f.name for f in dataclasses.fields(EpisodeConfig) if f.name not in JOB_FIELDS]
        unknown = sorted(set(value) - set(known))
        if unknown:
            raise L2SError(f"{what}: unknown setting {unknown[0]!r} (each job sets {', '.join(JOB_FIELDS)}; "
                           f"known: {', '.join(known)})")
        return dict(value)
    raise L2SError(f"{what}: no check for this key")


def _check_episode(config: BenchConfig, source: str) -> None:
    """The episode table makes a valid episode of every utility and variant (EpisodeConfig's checks)."""
    try:
        for variant in (DEFAULT_VARIANT, *config.variants):
            config.episode_config(config.scenes[0], config.utilities[0], variant=variant)
    except (L2SError, TypeError) as error:
        raise L2SError(f"config {source}: {error}") from None


def parse_config(raw: dict, source: str = "config") -> BenchConfig:
    fields = {f.name: f for f in dataclasses.fields(BenchConfig)}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise L2SError(f"config {source}: unknown key {unknown[0]!r} (known: {', '.join(fields)})")
    for key in ("name", "scenes", "utilities"):
        if key not in raw:
            raise L2SError(f"config {source}: missing key {key!r}")
    values = {key: _check_value(key, value, f"config {source}: {key}") for key, value in raw.items()}
    config = BenchConfig(**values)
    _validate(config, source)
    return config


def resolved(config: BenchConfig) -> BenchConfig:
    """``config`` with every episode setting resolved on this machine (defaults filled in, the inference
    dtype's auto made float32 or bfloat16), so that every episode, its key and the results name the
    settings the run used."""
    episode = config.settings.to_dict()
    return dataclasses.replace(config, episode={key: value for key, value in episode.items() if key not in JOB_FIELDS})


def number_settings(config: BenchConfig) -> dict:
    """The settings that change a results folder's numbers: the resolved episode settings its utilities
    and variants read (the checkpoint by content), and Table 1's held-out seed."""
    settings = {"key_version": KEY_VERSION, "spearman_seed": config.spearman_seed}
    for utility in config.utilities:
        for variant in (DEFAULT_VARIANT, *config.variants):
            episode = config.episode_config(config.scenes[0], utility, variant=variant).number_settings()
            settings.update({key: value for key, value in episode.items() if key not in JOB_FIELDS})
    if "checkpoint" in settings:
        settings["checkpoint"] = checkpoint_digest(settings["checkpoint"])
    return settings


def settings_digest(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def settings_difference(stored: dict, settings: dict) -> list[str]:
    """'key: stored -> now' for each number-changing setting that differs between ``stored`` and ``settings``."""
    return [f"{key} {stored.get(key)!r} -> {settings.get(key)!r}" for key in sorted(stored.keys() | settings.keys())
            if json.dumps(stored.get(key)) != json.dumps(settings.get(key))]


def _validate(config: BenchConfig, source: str) -> None:
    for scene in config.scenes:
        try:
            resolve_scene(scene)
        except L2SError as error:
            raise L2SError(f"config {source}: {error}") from None
    for utility in config.utilities + config.noise_utilities:
        if utility in UTILITIES:
            continue
        if not is_plugin_spec(utility):
            raise L2SError(f"config {source}: unknown utility {utility!r} (known: {', '.join(known_names())})")
        resolve_utility(utility)  # a plugin that does not import, or is not a Utility: one line naming it
    missing = sorted(set(config.noise_utilities) - set(config.utilities))
    if missing:
        raise L2SError(f"config {source}: noise utility {missing[0]!r} is not among the utilities")

    for level in config.noise_levels:
        if level not in NOISES or level == NOISE_FREE:
            raise L2SError(f"config {source}: unknown noise level {level!r} (choose from "
                           f"{', '.join(name for name in NOISES if name != NOISE_FREE)})")
    if ORACLE not in config.utilities:
        raise L2SError(f"config {source}: utilities must include 'oracle' (efficiency is normalised by it)")
    if config.noise_episodes is not None and not config.noise_episodes <= config.episodes:
        raise L2SError(f"config {source}: noise_episodes must be between 1 and episodes ({config.episodes})")
    _validate_variants(config, source)
    _check_episode(config, source)


def split_variant(variant: str) -> tuple[str, str]:
    """``"planner/motion"`` -> (planner, motion)."""
    planner, _, motion = variant.partition("/")
    return planner, motion


def _validate_variants(config: BenchConfig, source: str) -> None:
    for variant in config.variants:
        planner, motion = split_variant(variant)
        if not planner or motion not in MOTION_MODES:
            raise L2SError(f"config {source}: variant {variant!r} must be 'planner/motion' with motion one of "
                           f"{', '.join(MOTION_MODES)}")
        try:
            planner_class(planner)
        except L2SError as error:
            raise L2SError(f"config {source}: variant {variant!r}: {error}") from None
    if DEFAULT_VARIANT in config.variants or len(set(config.variants)) != len(config.variants):
        raise L2SError(f"config {source}: variants must be distinct and leave out {DEFAULT_VARIANT!r} (it always runs)")
    missing = sorted(set(config.variant_utilities) - set(config.utilities))
    if missing:
        raise L2SError(f"config {source}: variant utility {missing[0]!r} is not among the utilities")
    if config.variant_episodes is not None and not config.variant_episodes <= config.episodes:
        raise L2SError(f"config {source}: variant_episodes must be between 1 and episodes ({config.episodes})")
