"""``EpisodeConfig``: everything that determines an episode, type- and range-checked."""

from __future__ import annotations

import inspect
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from l2s_mj.errors import L2SError, check_bool, check_float, check_int, check_str
from l2s_mj.geometry import CameraSpec
from l2s_mj.mapping import DEFAULT_RAY_BIN_DEG, resolve_ray_bin_statistic
from l2s_mj.planning import MOTION_MODES, check_lookahead, planner_class
from l2s_mj.planning.motion import DEFAULT_TRAVEL_LAMBDA
from l2s_mj.planning.registry import (
    DEFAULT_LOOKAHEAD_BEAM,
    DEFAULT_LOOKAHEAD_BUDGET,
    DEFAULT_LOOKAHEAD_DEPTH,
    LOOKAHEAD_SETTINGS,
    settings_read,
)
from l2s_mj.scenes.actors import ActorSettings
from l2s_mj.sensor.noises import NOISE_FREE, noise_kind
from l2s_mj.starts import DEFAULT_START_POLICY, START_POLICIES
from l2s_mj.utilities.learned import resolve_inference_dtype
from l2s_mj.utilities.plugins import utility_class

MAX_STEPS = 100_000  # episode length t_e; far above the paper's 200, far below what exhausts memory
MAX_SEED = 2**32 - 1  # numpy's and dm_control's RandomState bound
MAX_IMAGE_SIDE = 4096
MAX_START_INDEX = 10_000


def _check_episode_values(config: "EpisodeConfig") -> None:
    """Types and ranges of every EpisodeConfig value (one L2SError line naming the value)."""
    if isinstance(config.scene, Path):
        config.scene = str(config.scene)
    config.scene = check_str(config.scene, "episode: scene")
    config.utility = check_str(config.utility, "episode: utility", max_length=100)
    config.noise = check_str(config.noise, "episode: noise", max_length=100)
    config.steps = check_int(config.steps, "episode: steps", 0, MAX_STEPS)
    config.seed = check_int(config.seed, "episode: seed", 0, MAX_SEED)
    config.start_index = check_int(config.start_index, "episode: start_index", 0, MAX_START_INDEX)
    config.utility_stride = check_int(config.utility_stride, "episode: utility_stride", 1, MAX_IMAGE_SIDE)
    config.rerun_every = check_int(config.rerun_every, "episode: rerun_every", 1)
    config.max_visits = check_int(config.max_visits, "episode: max_visits", 1)
    config.lazy = check_bool(config.lazy, "episode: lazy")
    config.rerun_mesh = check_bool(config.rerun_mesh, "episode: rerun_mesh")
    config.clear_box_m = check_float(config.clear_box_m, "episode: clear_box_m", 0.0)
    config.collision_box_m = check_float(config.collision_box_m, "episode: collision_box_m", 0.0, open_low=True)
    config.ray_bin_deg = check_float(config.ray_bin_deg, "episode: ray_bin_deg", 0.0, 90.0, open_low=True)
    if not isinstance(config.camera, CameraSpec):
        raise L2SError(f"episode: camera must be a CameraSpec, got {type(config.camera).__name__}")
    check_int(config.camera.width, "episode: camera width", 1, MAX_IMAGE_SIDE)
    check_int(config.camera.height, "episode: camera height", 1, MAX_IMAGE_SIDE)
    check_float(config.camera.hfov_deg, "episode: camera hfov_deg", 0.0, 180.0, open_low=True)
    for name in ("rerun_path", "checkpoint"):
        value = getattr(config, name)
        if value is not None:
            setattr(config, name, check_str(str(value) if isinstance(value, Path) else value, f"episode: {name}"))
    config.planner = check_str(config.planner, "episode: planner", max_length=200)
    config.motion = check_str(config.motion, "episode: motion", max_length=100)
    config.travel_lambda = check_float(config.travel_lambda, "episode: travel_lambda", 0.0)
    for name in ("lookahead_depth", "lookahead_beam", "lookahead_budget"):
        setattr(config, name, check_int(getattr(config, name), f"episode: {name}", 1))
    config.device = check_str(config.device, "episode: device", max_length=100)

    try:
        config.inference_dtype = resolve_inference_dtype(config.inference_dtype, config.device)
    except L2SError as error:
        raise L2SError(f"episode: {error}") from None
    if config.starts not in START_POLICIES:
        raise L2SError(f"episode: unknown start policy {config.starts!r} (known: {', '.join(START_POLICIES)})")
    config.render_backend = check_str(config.render_backend, "episode: render_backend", max_length=100)
    config.mask_dynamic = check_bool(config.mask_dynamic, "episode: mask_dynamic")

    config.actors = ActorSettings.from_value(config.actors)
    if config.actors is not None and config.actors.count and config.render_backend == "raycast":
        raise L2SError("episode: actors need render_backend 'render' (the ray caster's copy of the scene does not move)")


PLANNER_OPTIONS = ("travel_lambda", *LOOKAHEAD_SETTINGS)  # read by some planners and motion modes
PLANNER_SETTINGS = ("planner", "motion", *PLANNER_OPTIONS)
LOGGING_SETTINGS = ("rerun_path", "rerun_every", "rerun_mesh", "rerun_oracle")  # what is logged, never a number
UTILITY_SETTINGS = ("checkpoint", "device", "inference_dtype")  # read only by a utility that names them


def check_planner_settings(config) -> None:
    """A known planner and motion mode, lambda >= 0, and a lookahead that can be met (one L2SError line)."""
    planner_class(config.planner)
    if config.motion not in MOTION_MODES:
        raise L2SError(f"motion mode {config.motion!r}: unknown (choose from {', '.join(MOTION_MODES)})")
    if config.planner == "lookahead":
        check_lookahead(config.lookahead_depth, config.lookahead_beam, config.lookahead_budget)


@dataclass
class EpisodeConfig:
    """Everything that determines an episode; the same config gives the same trace."""

    scene: str
    utility: str
    steps: int = 200
    seed: int = 0
    noise: str = NOISE_FREE
    camera: CameraSpec = field(default_factory=CameraSpec)
    utility_stride: int = 8
    ray_bin_deg: float | None = None  # None: the mapping room's DEFAULT_RAY_BIN_DEG
    ray_bin_statistic: str | None = None  # the ray kept per bin, "median" or "min"; None: the mapping room's default
    lazy: bool = True
    rerun_path: str | None = None
    rerun_every: int = 1  # log the map at most every k steps (1: whenever it changes)
    checkpoint: str | None = None
    device: str = "cpu"
    inference_dtype: str = "auto"  # the learned utility's precision: auto, float32 or bfloat16; resolved here
    start_index: int = 0
    starts: str = DEFAULT_START_POLICY  # start policy: "manifest", "informative" or "uniform" (l2s_mj.starts)
    clear_box_m: float = 6.0
    collision_box_m: float = 1.0
    max_visits: int = 2
    render_backend: str = "render"
    rerun_mesh: bool = True
    rerun_oracle: bool = False  # also log the oracle's scores of the candidates (never used to choose)
    actors: Any = None  # moving actors: l2s_mj.scenes.actors.ActorSettings or its dict; None: a static scene
    mask_dynamic: bool = False  # drop the actors' pixels (segmentation render) before integration
    planner: str = "greedy"  # a name of l2s_mj.planning.PLANNERS or a planner plugin
    motion: str = "teleport"  # l2s_mj.planning.MOTION_MODES: "teleport", "local" or "cost_aware"
    travel_lambda: float = DEFAULT_TRAVEL_LAMBDA  # cost_aware: score * exp(-lambda * travel metres)
    lookahead_depth: int = DEFAULT_LOOKAHEAD_DEPTH
    lookahead_beam: int = DEFAULT_LOOKAHEAD_BEAM
    lookahead_budget: int = DEFAULT_LOOKAHEAD_BUDGET  # utility evaluations per step in simulated branches

    def __post_init__(self):
        if isinstance(self.camera, dict):
            self.camera = CameraSpec(**self.camera)
        if self.ray_bin_deg is None:
            self.ray_bin_deg = DEFAULT_RAY_BIN_DEG
        _check_episode_values(self)

        self.ray_bin_statistic = resolve_ray_bin_statistic(self.ray_bin_statistic)
        if self.utility_stride < 1 or self.rerun_every < 1:
            raise L2SError("episode: utility_stride and rerun_every must be >= 1")
        check_planner_settings(self)
        noise_kind(self.noise)

    def to_dict(self) -> dict:
        values = asdict(self)
        values["camera"] = asdict(self.camera)
        values["actors"] = self.actors.to_dict() if self.actors is not None else None
        return values

    def number_settings(self) -> dict:
        """The resolved settings that change this episode's numbers: every field but the logging ones,
        the utility settings (checkpoint path, device, precision) only when the utility's constructor
        names them, the planner settings only those its planner and motion mode read."""
        accepted = inspect.signature(utility_class(self.utility).__init__).parameters
        read = set(settings_read(self.planner, self.motion))
        left_out = {*LOGGING_SETTINGS, *(name for name in UTILITY_SETTINGS if name not in accepted),
                    *(name for name in PLANNER_OPTIONS if name not in read)}
        return {name: value for name, value in self.to_dict().items() if name not in left_out}
