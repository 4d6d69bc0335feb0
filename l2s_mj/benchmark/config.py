"""Benchmark configs: TOML files, by name from ``eval/configs/`` or by path."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from l2s_mj.benchmark.digests import checkpoint_digest
from l2s_mj.episode import MAX_IMAGE_SIDE, MAX_SEED, MAX_STEPS
from l2s_mj.errors import L2SError, check_bool, check_float, check_int, check_str
from l2s_mj.geometry import CameraSpec
from l2s_mj.planning import MOTION_MODES, check_lookahead, planner_class
from l2s_mj.planning.motion import DEFAULT_TRAVEL_LAMBDA
from l2s_mj.planning.registry import (
    DEFAULT_LOOKAHEAD_BEAM,
    DEFAULT_LOOKAHEAD_BUDGET,
    DEFAULT_LOOKAHEAD_DEPTH,
    variant_settings,
)
from l2s_mj.scenes import resolve_scene
from l2s_mj.scenes.actors import ActorSettings
from l2s_mj.sensor.noises import NOISE_FREE, NOISES
from l2s_mj.starts import DEFAULT_START_POLICY, START_POLICIES
from l2s_mj.utilities import UTILITIES
from l2s_mj.utilities.learned import AUTO, resolve_inference_dtype
from l2s_mj.utilities.plugins import is_plugin_spec, known_names, resolve_utility
from l2s_mj.utilities.registry import LEARNED, ORACLE

CONFIG_DIR = Path(__file__).resolve().parents[2] / "eval" / "configs"


@dataclass(frozen=True)
class BenchConfig:
    """One benchmark: which scenes, utilities, episodes and noise cases, and the camera."""

    name: str
    scenes: tuple[str, ...]
    utilities: tuple[str, ...]
    episodes: int = 2
    steps: int = 200
    seed: int = 0
    width: int = CameraSpec.width
    height: int = CameraSpec.height
    hfov_deg: float = CameraSpec.hfov_deg
    noise_levels: tuple[str, ...] = ()
    noise_utilities: tuple[str, ...] = ()
    noise_episodes: int | None = None  # noise cases run from the first this many starts (None: all)
    spearman_data: tuple[str, ...] = field(default=())
    spearman_episodes: int = 0
    spearman_seed: int = 100
    checkpoint: str | None = None
    lazy: bool = True
    rerun: bool = True
    starts: str = DEFAULT_START_POLICY  # start policy (l2s_mj.starts.START_POLICIES)
    actors: dict | None = None  # moving actors (l2s_mj.scenes.actors.ActorSettings as a table); None: static scenes
    mask_dynamic: bool = False  # drop the actors' pixels before integration (EpisodeConfig.mask_dynamic)
    variants: tuple[str, ...] = ()  # more "planner/motion" runs beside the paper's greedy/teleport
    variant_utilities: tuple[str, ...] = ()  # the utilities the variants run (empty: all)
    variant_episodes: int | None = None  # variants run from the first this many starts (None: all)
    travel_lambda: float = DEFAULT_TRAVEL_LAMBDA
    lookahead_depth: int = DEFAULT_LOOKAHEAD_DEPTH
    lookahead_beam: int = DEFAULT_LOOKAHEAD_BEAM
    lookahead_budget: int = DEFAULT_LOOKAHEAD_BUDGET
    inference_dtype: str = AUTO  # the learned utility's precision (utilities.learned.INFERENCE_DTYPE_CHOICES)

    @property
    def variant_runs(self) -> tuple[str, ...]:
        """The utilities the variants run."""
        return self.variant_utilities or self.utilities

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


def load_config(name_or_path: str, **overrides) -> BenchConfig:
    """Read and validate a config; ``overrides`` replace keys (None values are ignored)."""
    path = _resolve(name_or_path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise L2SError(f"config {path}: not valid TOML ({error})") from None
    raw.update({key: value for key, value in overrides.items() if value is not None})
    return parse_config(raw, source=str(path))


LIST_KEYS = ("scenes", "utilities", "noise_levels", "noise_utilities", "spearman_data", "variants", "variant_utilities")
MAX_EPISODES = 10_000
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
# the settings that change an episode's numbers: a results folder holds results of one value of each
NUMBER_SETTINGS = ("steps", "seed", "width", "height", "hfov_deg", "lazy", "checkpoint", "spearman_seed", "starts", "actors",
                   "mask_dynamic")
DEFAULT_VARIANT = "greedy/teleport"


def _check_value(key: str, value, what: str):
    """One config value, type- and range-checked (the episode room's bounds for steps, seed, image)."""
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
    bounds = {"episodes": (1, MAX_EPISODES), "steps": (1, MAX_STEPS), "seed": (0, MAX_SEED),
              "width": (1, MAX_IMAGE_SIDE), "height": (1, MAX_IMAGE_SIDE), "noise_episodes": (1, MAX_EPISODES),
              "spearman_episodes": (0, MAX_EPISODES), "spearman_seed": (0, MAX_SEED),
              "variant_episodes": (1, MAX_EPISODES), "lookahead_depth": (1, MAX_EPISODES),
              "lookahead_beam": (1, MAX_EPISODES), "lookahead_budget": (1, 10**9)}
    if key in bounds:
        return check_int(value, what, *bounds[key])
    if key == "hfov_deg":
        value = check_float(value, what, 0.0, 180.0, open_low=True)
        if value == 180.0:
            raise L2SError(f"{what} must be below 180, got {value}")
        return value
    if key == "actors":
        return ActorSettings.from_value(value).to_dict()
    if key == "travel_lambda":
        return check_float(value, what, 0.0)
    if key in ("lazy", "rerun", "mask_dynamic"):
        return check_bool(value, what)
    if key == "checkpoint":
        return check_str(value, what)
    if key == "inference_dtype":
        try:
            resolve_inference_dtype(value)
        except L2SError as error:
            raise L2SError(f"{what}: {error}") from None
        return value
    raise L2SError(f"{what}: no check for this key")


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


def number_settings(config: BenchConfig) -> dict:
    """The config's settings that change numbers (the checkpoint by content, when ``learned`` runs)."""
    settings = {key: getattr(config, key) for key in NUMBER_SETTINGS}
    if LEARNED in config.utilities:
        settings["checkpoint"] = checkpoint_digest(config.checkpoint)
    else:
        settings["checkpoint"] = None
    if config.variants:
        settings.update({key: getattr(config, key) for key in variant_settings()})
    settings["inference_dtype"] = resolve_inference_dtype(config.inference_dtype) if LEARNED in config.utilities else None
    return settings


def resolved(config: BenchConfig) -> BenchConfig:
    """``config`` with its inference dtype resolved on this machine (auto -> float32 or bfloat16), so that
    every episode, its key and the results name the one precision the run used."""
    return dataclasses.replace(config, inference_dtype=resolve_inference_dtype(config.inference_dtype))


def settings_digest(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def settings_difference(stored: dict, settings: dict) -> list[str]:
    """'key: stored -> now' for each stored number-changing setting that differs from ``settings``."""
    return [f"{key} {stored[key]!r} -> {settings.get(key)!r}" for key in sorted(stored)
            if json.dumps(stored[key]) != json.dumps(settings.get(key))]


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
    if config.starts not in START_POLICIES:
        raise L2SError(f"config {source}: unknown start policy {config.starts!r} (known: {', '.join(START_POLICIES)})")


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
        if planner == "lookahead":
            try:
                check_lookahead(config.lookahead_depth, config.lookahead_beam, config.lookahead_budget)
            except L2SError as error:
                raise L2SError(f"config {source}: {error}") from None
    if DEFAULT_VARIANT in config.variants or len(set(config.variants)) != len(config.variants):
        raise L2SError(f"config {source}: variants must be distinct and leave out {DEFAULT_VARIANT!r} (it always runs)")
    missing = sorted(set(config.variant_utilities) - set(config.utilities))
    if missing:
        raise L2SError(f"config {source}: variant utility {missing[0]!r} is not among the utilities")
    if config.variant_episodes is not None and not config.variant_episodes <= config.episodes:
        raise L2SError(f"config {source}: variant_episodes must be between 1 and episodes ({config.episodes})")
