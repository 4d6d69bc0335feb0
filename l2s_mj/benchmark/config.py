"""Benchmark configs: TOML files, by name from ``eval/configs/`` or by path."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from l2s_mj.errors import L2SError

CONFIG_DIR = Path(__file__).resolve().parents[2] / "eval" / "configs"
NOISE_LEVELS = ("none", "low", "medium", "high", "very_high", "stereo")


@dataclass(frozen=True)
class BenchConfig:
    """One benchmark: which scenes, utilities, episodes and noise cases, and the camera."""

    name: str
    scenes: tuple[str, ...]
    utilities: tuple[str, ...]
    episodes: int = 2
    steps: int = 200
    seed: int = 0
    width: int = 640
    height: int = 480
    hfov_deg: float = 90.0
    noise_levels: tuple[str, ...] = ()
    noise_utilities: tuple[str, ...] = ()
    noise_episodes: int | None = None  # noise cases run from the first this many starts (None: all)
    spearman_data: tuple[str, ...] = field(default=())
    spearman_episodes: int = 0
    spearman_seed: int = 100
    checkpoint: str | None = None
    lazy: bool = True
    rerun: bool = True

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


def parse_config(raw: dict, source: str = "config") -> BenchConfig:
    fields = {f.name: f for f in dataclasses.fields(BenchConfig)}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise L2SError(f"config {source}: unknown key {unknown[0]!r} (known: {', '.join(fields)})")
    for key in ("name", "scenes", "utilities"):
        if key not in raw:
            raise L2SError(f"config {source}: missing key {key!r}")
    values = {}
    for key, value in raw.items():
        if key in ("scenes", "utilities", "noise_levels", "noise_utilities", "spearman_data"):
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise L2SError(f"config {source}: {key} must be a list of strings")
            value = tuple(value)
        values[key] = value
    config = BenchConfig(**values)
    _validate(config, source)
    return config


def _validate(config: BenchConfig, source: str) -> None:
    from l2s_mj.scenes import resolve_scene
    from l2s_mj.utilities import UTILITIES

    for scene in config.scenes:
        try:
            resolve_scene(scene)
        except L2SError as error:
            raise L2SError(f"config {source}: {error}") from None
    for utility in config.utilities + config.noise_utilities:
        if utility not in UTILITIES:
            raise L2SError(f"config {source}: unknown utility {utility!r} (known: {', '.join(UTILITIES)})")
    missing = sorted(set(config.noise_utilities) - set(config.utilities))
    if missing:
        raise L2SError(f"config {source}: noise utility {missing[0]!r} is not among the utilities")
    for level in config.noise_levels:
        if level not in NOISE_LEVELS or level == "none":
            raise L2SError(f"config {source}: unknown noise level {level!r}")
    if "oracle" not in config.utilities:
        raise L2SError(f"config {source}: utilities must include 'oracle' (efficiency is normalised by it)")
    for key in ("episodes", "steps", "width", "height"):
        if int(getattr(config, key)) < 1:
            raise L2SError(f"config {source}: {key} must be >= 1")
    if config.noise_episodes is not None and not 1 <= int(config.noise_episodes) <= int(config.episodes):
        raise L2SError(f"config {source}: noise_episodes must be between 1 and episodes ({config.episodes})")
    if int(config.spearman_episodes) < 0:
        raise L2SError(f"config {source}: spearman_episodes must be >= 0")
