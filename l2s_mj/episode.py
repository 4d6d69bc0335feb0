"""One exploration episode (paper section 4.4), the loop shared by ``l2s explore``, datagen, the
dm_control task and the benchmark.

``World`` holds a scene, its depth camera, the map and the rig collision check; ``Explorer`` adds
the candidate set and greedy selection and advances one step at a time (``reset``,
``candidates``, ``select``, ``step``); ``run_episode`` drives an ``Explorer`` greedily for
t = 0..steps and returns a ``Trace``; ``replay`` re-integrates a trace's viewpoints with
noise-free depth (the paper's noise protocol).
"""

from __future__ import annotations

import json
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.planning import CandidateSet, GreedySelector, PoseLattice
from l2s_mj.starts import DEFAULT_START_POLICY, scene_fingerprint, start_pose

PHASES = ("render", "integrate", "score", "select")
RIG_GEOM = "rig_box"
RIG_JOINT = "rig_joint"
HULL_GROUP = 3
TRACE_VERSION = 2
GROUND_TRUTH_CACHE = 1024
TIE_BREAK_UTILITY = "unobserved_voxel"


MAX_STEPS = 100_000  # episode length t_e; far above the paper's 200, far below what exhausts memory
MAX_SEED = 2**32 - 1  # numpy's and dm_control's RandomState bound
MAX_IMAGE_SIDE = 4096
MAX_START_INDEX = 10_000


def _check_episode_values(config: "EpisodeConfig") -> None:
    """Types and ranges of every EpisodeConfig value (one L2SError line naming the value)."""
    from l2s_mj.errors import check_bool, check_float, check_int, check_str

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
    config.device = check_str(config.device, "episode: device", max_length=100)
    config.render_backend = check_str(config.render_backend, "episode: render_backend", max_length=100)


@dataclass
class EpisodeConfig:
    """Everything that determines an episode; the same config gives the same trace."""

    scene: str
    utility: str
    steps: int = 200
    seed: int = 0
    noise: str = "none"
    camera: CameraSpec = field(default_factory=CameraSpec)
    utility_stride: int = 8
    ray_bin_deg: float | None = None  # None: the mapping room's DEFAULT_RAY_BIN_DEG
    ray_bin_statistic: str | None = None  # the ray kept per bin, "median" or "min"; None: the mapping room's default
    lazy: bool = True
    rerun_path: str | None = None
    rerun_every: int = 1  # log the map at most every k steps (1: whenever it changes)
    checkpoint: str | None = None
    device: str = "cpu"
    start_index: int = 0
    starts: str = DEFAULT_START_POLICY  # start policy: "manifest", "informative" or "uniform" (l2s_mj.starts)
    clear_box_m: float = 6.0
    collision_box_m: float = 1.0
    max_visits: int = 2
    render_backend: str = "render"
    rerun_mesh: bool = True
    rerun_oracle: bool = False  # also log the oracle's scores of the candidates (never used to choose)

    def __post_init__(self):
        if isinstance(self.camera, dict):
            self.camera = CameraSpec(**self.camera)
        if self.ray_bin_deg is None:
            from l2s_mj.mapping import DEFAULT_RAY_BIN_DEG

            self.ray_bin_deg = DEFAULT_RAY_BIN_DEG
        _check_episode_values(self)
        from l2s_mj.mapping import resolve_ray_bin_statistic

        self.ray_bin_statistic = resolve_ray_bin_statistic(self.ray_bin_statistic)
        if self.utility_stride < 1 or self.rerun_every < 1:
            raise L2SError("episode: utility_stride and rerun_every must be >= 1")
        from l2s_mj.sensor import SENSOR_NOISES

        if self.noise not in SENSOR_NOISES:
            raise L2SError(f"noise level {self.noise!r}: unknown (choose from {', '.join(SENSOR_NOISES)})")

    def to_dict(self) -> dict:
        values = asdict(self)
        values["camera"] = asdict(self.camera)
        return values


@dataclass
class StepState:
    """What an observer sees after step ``t``'s measurement was integrated (``map`` is read-only)."""

    t: int
    map: Any
    pose: np.ndarray
    neighbours: np.ndarray
    obs_surf: float
    scene: Any
    episode_seed: int
    start_index: int
    context: dict
    frame: Any = None
    candidates: np.ndarray | None = None
    scores: np.ndarray | None = None
    chosen: int = 0
    collided: bool = False
    stereo_pair: tuple | None = None


class Observer(Protocol):
    def on_step(self, state: StepState) -> None: ...


@dataclass
class Trace:
    """A finished episode: per step t = 0..T the pose, ObsSurf(M_t), candidate count, phase times."""

    scene: str
    scene_fingerprint: str
    utility: str
    seed: int
    start_index: int
    noise: str
    config: dict
    poses: np.ndarray
    obs_surf: np.ndarray
    candidate_counts: np.ndarray
    phase_times: dict
    collision_steps: list
    lazy: dict
    surface_voxels: int
    wall_seconds: float = 0.0

    @property
    def efficiency(self) -> float:
        """sum_t ObsSurf(M_t), the paper's (unnormalised) exploration efficiency."""
        return float(np.sum(self.obs_surf))

    @property
    def coverage(self) -> np.ndarray:
        """C_t = ObsSurf(M_t) / |Surf|, the fraction of the ground-truth surface observed (0-1)."""
        return np.asarray(self.obs_surf, dtype=np.float64) / max(int(self.surface_voxels), 1)

    @property
    def plateau_steps(self) -> list:
        """Steps on which every active candidate had the same score (the planner's tie-break chose)."""
        return list(self.lazy.get("plateau_steps", []))

    @property
    def collisions(self) -> int:
        return len(self.collision_steps)

    @property
    def lazy_savings(self) -> int:
        return int(self.lazy.get("saved", 0))

    def to_json(self) -> str:
        return json.dumps({
            "version": TRACE_VERSION,
            "scene": self.scene,
            "scene_fingerprint": self.scene_fingerprint,
            "utility": self.utility,
            "seed": self.seed,
            "start_index": self.start_index,
            "noise": self.noise,
            "config": self.config,
            "steps": len(self.poses) - 1,
            "poses": np.asarray(self.poses).tolist(),
            "obs_surf": np.asarray(self.obs_surf).tolist(),
            "efficiency": self.efficiency,
            "candidate_counts": np.asarray(self.candidate_counts).tolist(),
            "phase_times": {k: list(map(float, v)) for k, v in self.phase_times.items()},
            "collisions": self.collisions,
            "collision_steps": list(self.collision_steps),
            "lazy": self.lazy,
            "surface_voxels": int(self.surface_voxels),
            "wall_seconds": self.wall_seconds,
        }, indent=1)

    @classmethod
    def from_json(cls, text: str, source: str = "trace") -> "Trace":
        try:
            data = json.loads(text)
            poses = np.asarray(data["poses"], dtype=np.float64)
            obs_surf = np.asarray(data["obs_surf"], dtype=np.float64)
            trace = cls(
                scene=str(data["scene"]), scene_fingerprint=str(data["scene_fingerprint"]),
                utility=str(data["utility"]), seed=int(data["seed"]),
                start_index=int(data["start_index"]), noise=str(data["noise"]),
                config=dict(data["config"]), poses=poses, obs_surf=obs_surf,
                candidate_counts=np.asarray(data["candidate_counts"], dtype=np.int64),
                phase_times={k: list(v) for k, v in data["phase_times"].items()},
                collision_steps=list(data["collision_steps"]), lazy=dict(data["lazy"]),
                surface_voxels=int(data["surface_voxels"]), wall_seconds=float(data.get("wall_seconds", 0.0)),
            )
            steps = int(data["steps"])
        except (ValueError, KeyError, TypeError, AttributeError) as error:
            raise L2SError(f"{source}: truncated or not an l2s trace ({type(error).__name__}: {error})") from None
        if poses.ndim != 2 or poses.shape != (steps + 1, 6) or obs_surf.shape != (steps + 1,):
            raise L2SError(f"{source}: truncated trace (expected {steps + 1} poses and ObsSurf values)")
        return trace

    @classmethod
    def load(cls, path) -> "Trace":
        try:
            text = Path(path).read_text()
        except OSError as error:
            raise L2SError(f"trace {path}: cannot read ({error.strerror})") from None
        return cls.from_json(text, source=f"trace {path}")


class RigCollision:
    """MuJoCo contact test of the rig's box against the scene's collision hulls (geom group 3)."""

    def __init__(self, model):
        import mujoco

        self._mujoco = mujoco
        self.model = model
        self.data = mujoco.MjData(model)
        box = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, RIG_GEOM)
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, RIG_JOINT)
        if box < 0 or joint < 0:
            raise L2SError(f"scene model: no {RIG_GEOM!r} geom or {RIG_JOINT!r} joint")
        self.box = box
        self.qpos_address = int(model.jnt_qposadr[joint])
        self.hulls = np.asarray(model.geom_group) == HULL_GROUP

    def place(self, data, pose) -> None:
        """Set the rig's free joint to ``pose`` (the rig body frame is the RDF camera frame)."""
        pose = Pose.from_array(pose)
        quat = np.zeros(4)
        self._mujoco.mju_mat2Quat(quat, pose.rotation().reshape(-1))
        data.qpos[self.qpos_address:self.qpos_address + 3] = pose.position
        data.qpos[self.qpos_address + 3:self.qpos_address + 7] = quat

    def contacts(self, pose) -> int:
        """Number of penetrating contacts between the rig box and a hull at ``pose``."""
        self.place(self.data, pose)
        self._mujoco.mj_forward(self.model, self.data)
        count = 0
        for contact in self.data.contact[:self.data.ncon]:
            pair = (int(contact.geom1), int(contact.geom2))
            if self.box in pair and contact.dist < 0:
                other = pair[1] if pair[0] == self.box else pair[0]
                count += bool(self.hulls[other])
        return count


class World:
    """A scene, its depth camera (with the noise level), the map and the rig collision check.

    ``map`` exists after ``reset_map(start_pose)``.
    """

    def __init__(self, config: EpisodeConfig, model=None):
        import mujoco

        from l2s_mj.mapping import Grid
        from l2s_mj.scenes import load_scene
        from l2s_mj.sensor import DepthCamera, StereoDepth

        self.config = config
        self.scene = load_scene(config.scene)
        self.model = model if model is not None else mujoco.MjModel.from_xml_path(str(self.scene.xml_path))
        backend = "render" if config.noise == "stereo" else config.render_backend
        self.camera = DepthCamera(self.model, config.camera, backend=backend)
        self.stereo = StereoDepth(self.camera) if config.noise == "stereo" else None
        self.stereo_pair = None
        self.rig = RigCollision(self.model)
        self.grid = Grid.from_scene(self.scene)
        self.surface_flat = self.scene.surface_flat
        self.map = None
        self._ground_truth_cache: OrderedDict[bytes, object] = OrderedDict()

    def reset_map(self, start_pose) -> None:
        from l2s_mj.mapping import VoxelMap

        self.map = VoxelMap(self.grid)
        self.map.clear_box(np.asarray(start_pose[:3], float), self.config.clear_box_m)

    def measure(self, pose, step: int, noise: str | None = None):
        """Render depth at ``pose`` (with noise), reduce it to rays; returns (frame, rays, seconds)."""
        from l2s_mj.sensor import apply_noise

        noise = self.config.noise if noise is None else noise
        start = time.perf_counter()
        self.stereo_pair = None
        if noise == "stereo":
            self.stereo_pair = self.camera.render_stereo(Pose.from_array(pose))
            frame = self.stereo.depth_from_pair(*self.stereo_pair, Pose.from_array(pose))
        else:
            frame = self.camera.render(Pose.from_array(pose))
        if noise not in ("none", "stereo"):
            rng = np.random.default_rng([self.config.seed, self.config.start_index, step])
            frame = apply_noise(frame, noise, seed=rng)
        rays = self.reduce(frame)
        return frame, rays, time.perf_counter() - start

    def reduce(self, frame):
        """The rays a depth frame inserts into the map (the configured ray reduction)."""
        from l2s_mj.mapping import frame_rays

        return frame_rays(frame, self.config.ray_bin_deg, self.config.ray_bin_statistic)

    def ground_truth_rays(self, pose):
        """Noise-free rays measured at ``pose`` (a Pose or [6]; the oracle's and datagen's ray source).

        The scene is static, so a pose's rays never change: the last ``GROUND_TRUTH_CACHE`` poses'
        rays are kept, and the oracle's repeated (lazy) evaluations render each pose once.
        """
        pose = pose if isinstance(pose, Pose) else Pose.from_array(pose)
        key = pose.as_array().tobytes()
        rays = self._ground_truth_cache.get(key)
        if rays is None:
            rays = self.reduce(self.camera.render(pose))
            self._ground_truth_cache[key] = rays
            if len(self._ground_truth_cache) > GROUND_TRUTH_CACHE:
                self._ground_truth_cache.popitem(last=False)
        else:
            self._ground_truth_cache.move_to_end(key)
        return rays

    def integrate(self, rays) -> float:
        start = time.perf_counter()
        self.map.integrate(rays)
        return time.perf_counter() - start

    def obs_surf(self) -> float:
        from l2s_mj.mapping import obs_surf

        return float(obs_surf(self.map, self.surface_flat))

    def map_collides(self, positions) -> np.ndarray:
        return self.map.collides(np.asarray(positions, float), size=self.config.collision_box_m)

    def close(self) -> None:
        self.camera.close()


class Explorer:
    """An episode as a stepper: ``reset()``, then ``step(index)`` for t = 0..steps.

    ``candidates()`` lists the current candidate poses; ``step(i)`` moves to the i-th, measures,
    integrates and grows the candidate set; ``select()`` is the greedy (lazy unless configured
    otherwise) choice of the utility. ``run_episode`` and the dm_control task drive this object.
    """

    def __init__(self, config: EpisodeConfig, model=None, observer: Observer | None = None):
        from l2s_mj.utilities import make_utility
        from l2s_mj.utilities.registry import utility_class

        utility_class(config.utility)
        self.config = config
        self.world = World(config, model=model)
        try:
            self.scene = self.world.scene
            self.lattice = PoseLattice()
            self.start_pose = start_pose(self.scene, config.starts, config.start_index, config.seed,
                                         config.collision_box_m)
            self.context = self._utility_context()
            self.utility = make_utility(config.utility, **self.context)
            self.tie_break = make_utility(TIE_BREAK_UTILITY, **self.context)
        except BaseException:
            self.world.close()
            raise
        self.observer = observer
        self.recorder = None
        self.t = 0

    def _utility_context(self) -> dict:
        return {
            "camera_spec": self.config.camera,
            "surface_flat": self.world.surface_flat,
            "ray_source": self.world.ground_truth_rays,
            "stride": self.config.utility_stride,
            "device": self.config.device,
            "seed": self.config.seed,
        } | ({"checkpoint": self.config.checkpoint} if self.config.checkpoint else {})

    @property
    def map(self):
        return self.world.map

    @property
    def done(self) -> bool:
        return self.t > self.config.steps

    def reset(self) -> None:
        """A fresh map with the (6 m)^3 box around the start cleared, and the start as only candidate."""
        self.world.reset_map(self.start_pose)
        self.candidate_set = CandidateSet(self.lattice, self.scene.bounds_min, self.scene.bounds_max,
                                          self.config.max_visits)
        self.candidate_set.add(self.lattice.keys(self.start_pose))
        self.selector = GreedySelector(self._score, lazy=self.config.lazy, rescore_batch=self.utility.rescore_batch,
                                       tie_break=self._tie_break_score, score_floor=self.utility.score_floor)
        self.t = 0
        self.poses: list[np.ndarray] = []
        self.obs_surf: list[float] = []
        self.candidate_counts: list[int] = []
        self.phase_times = {phase: [] for phase in PHASES}
        self.collision_steps: list[int] = []
        self._pending = {"score": 0.0, "select": 0.0}
        self.wall_start = time.perf_counter()

    def _score(self, poses: np.ndarray) -> np.ndarray:
        return self.utility.score(self.world.map, poses)

    def _tie_break_score(self, poses: np.ndarray) -> np.ndarray:
        return self.tie_break.score(self.world.map, poses)

    def candidates(self) -> np.ndarray:
        """Poses [K, 6] of the current candidates (insertion order; ``step`` takes an index into it)."""
        return self.candidate_set.poses(self.candidate_set.active())

    def candidate_scores(self) -> np.ndarray:
        """Cached utility scores of ``candidates()`` (NaN where never scored)."""
        active = self.candidate_set.active()
        scores = self.candidate_set.score[active].copy()
        scores[self.candidate_set.scored_at[active] < 0] = np.nan
        return scores

    def select(self) -> int:
        """Greedy choice among ``candidates()`` (an index into it)."""
        self._check_running()
        start = time.perf_counter()
        scored_before = self.selector.stats.score_seconds
        entry = self.selector.select(self.candidate_set, self.t)
        scoring = self.selector.stats.score_seconds - scored_before
        self._pending["score"] += scoring
        self._pending["select"] += time.perf_counter() - start - scoring
        return int(np.searchsorted(self.candidate_set.active(), entry))

    def _check_running(self) -> None:
        if self.t > self.config.steps:
            raise L2SError(f"episode: already finished its {self.config.steps} steps")

    def step(self, index: int) -> StepState:
        """Move to candidate ``index``, measure, integrate, record; returns the step's state."""
        self._check_running()
        active = self.candidate_set.active()
        if not 0 <= int(index) < len(active):
            raise L2SError(f"episode step {self.t}: candidate index {index} out of range (0..{len(active) - 1})")
        if self.recorder is not None:
            self.recorder.before_step(self)
        candidate_poses = self.candidate_set.poses(active)
        scores = self.candidate_scores()
        entry = int(active[int(index)])
        pose = self.candidate_set.poses([entry])[0]
        collided = self.world.rig.contacts(pose) > 0
        frame, rays, render_s = self.world.measure(pose, self.t)
        integrate_s = self.world.integrate(rays)
        self.candidate_set.visit(entry)
        neighbour_keys = self.candidate_set.expand(entry, self.world.map_collides)
        obs_surf = self.world.obs_surf()
        self.poses.append(pose)
        self.obs_surf.append(obs_surf)
        self.candidate_counts.append(len(active))
        for phase, seconds in (("render", render_s), ("integrate", integrate_s),
                               ("score", self._pending["score"]), ("select", self._pending["select"])):
            self.phase_times[phase].append(seconds)
        self._pending = {"score": 0.0, "select": 0.0}
        if collided:
            self.collision_steps.append(self.t)
        state = StepState(
            t=self.t, map=self.world.map, pose=pose, neighbours=self.lattice.poses(neighbour_keys)
            if len(neighbour_keys) else np.zeros((0, 6)), obs_surf=obs_surf, scene=self.scene,
            episode_seed=self.config.seed, start_index=self.config.start_index, context=self.context,
            frame=frame, candidates=candidate_poses, scores=scores, chosen=int(index), collided=collided,
            stereo_pair=self.world.stereo_pair)
        if self.observer is not None:
            self.observer.on_step(state)
        if self.recorder is not None:
            self.recorder.log_step(state)
        self.t += 1
        return state

    def trace(self) -> Trace:
        return Trace(
            scene=self.scene.name, scene_fingerprint=scene_fingerprint(self.scene),
            utility=self.config.utility, seed=self.config.seed, start_index=self.config.start_index,
            noise=self.config.noise, config=self.config.to_dict(),
            poses=np.asarray(self.poses).reshape(-1, 6), obs_surf=np.asarray(self.obs_surf),
            candidate_counts=np.asarray(self.candidate_counts, dtype=np.int64),
            phase_times={k: list(v) for k, v in self.phase_times.items()},
            collision_steps=list(self.collision_steps), lazy=self.selector.stats.as_dict(),
            surface_voxels=len(self.world.surface_flat), wall_seconds=time.perf_counter() - self.wall_start,
        )

    def close(self) -> None:
        """Release the renderer; dropping the selector (it holds ``self._score``) frees the map at once."""
        if self.recorder is not None:
            self.recorder.abort()
            self.recorder = None
        self.selector = None
        self.world.close()


def run_episode(config: EpisodeConfig, observer: Observer | None = None, progress: bool = False,
                recording=None, recording_prefix: str = "", recording_colour=None) -> Trace:
    """Greedy exploration for t = 0..steps; writes ``config.rerun_path`` when set, else logs into
    ``recording`` (an ``episode_log.Recording`` shared by several runs) under ``recording_prefix``,
    its time series drawn in ``recording_colour``."""
    explorer = Explorer(config, observer=observer)
    try:
        explorer.reset()
        if config.rerun_path:
            from l2s_mj.episode_log import record_run

            explorer.recorder = record_run(config.rerun_path, explorer, every=config.rerun_every,
                                           mesh=config.rerun_mesh, log_oracle=config.rerun_oracle)
        elif recording is not None:
            from l2s_mj.episode_log import RunRecorder

            explorer.recorder = RunRecorder(recording, explorer, prefix=recording_prefix, mesh=config.rerun_mesh,
                                            series_colour=recording_colour)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=config.steps + 1, desc=f"{config.utility} on {explorer.scene.name}", unit="step")
        while not explorer.done:
            state = explorer.step(explorer.select())
            if bar is not None:
                bar.update(1)
                bar.set_postfix(obs_surf=f"{state.obs_surf:.1f}", candidates=len(state.candidates))
        if bar is not None:
            bar.close()
        trace = explorer.trace()
        if explorer.recorder is not None:
            explorer.recorder.close()
            explorer.recorder = None
        return trace
    finally:
        explorer.close()


def replay(trace: Trace, scene: str | None = None) -> np.ndarray:
    """ObsSurf(M_t) of the trace's viewpoints re-integrated with noise-free depth."""
    config_values = dict(trace.config)
    config_values.update(noise="none", rerun_path=None)
    if scene is not None:
        config_values["scene"] = scene
    try:
        config = EpisodeConfig(**config_values)
    except TypeError as error:
        raise L2SError(f"trace: its config does not fit this version ({error})") from None
    world = World(config)
    try:
        if world.scene.name != trace.scene or scene_fingerprint(world.scene) != trace.scene_fingerprint:
            raise L2SError(f"trace of scene {trace.scene!r} does not match scene {world.scene.name!r} "
                           "(different name or contents)")
        world.reset_map(trace.poses[0])
        curve = []
        for step, pose in enumerate(trace.poses):
            _, rays, _ = world.measure(pose, step, noise="none")
            world.integrate(rays)
            curve.append(world.obs_surf())
        return np.asarray(curve)
    finally:
        world.close()


def replay_efficiency(trace: Trace, scene: str | None = None) -> float:
    """Efficiency (sum_t ObsSurf) of the trace's viewpoints under noise-free depth."""
    return float(np.sum(replay(trace, scene)))
