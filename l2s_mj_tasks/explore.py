"""The exploration episode as a dm_control task (suite style): Physics, Task, ``make``.

The Task owns an ``l2s_mj.episode.Explorer`` (map, candidate set, utility) and drives the same
step machinery as ``l2s explore``. Observation: the depth image, the candidate poses padded to
``max_candidates`` with a mask, their multi-scale map inputs, ObsSurf(M_t) and, when the task
has a utility, the utility's candidate scores (lazily evaluated upper bounds, exact for the
best one, so their masked argmax is ``l2s explore``'s greedy choice). Action: the index of the
chosen candidate. Reward: the ObsSurf gain. The episode ends after ``steps`` moves (t = t_e).
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from l2s_mj.episode import EpisodeConfig, Explorer
from l2s_mj.errors import L2SError, check_bool, check_int
from l2s_mj.geometry import CameraSpec
from l2s_mj.mapping import MultiScaleConfig, multiscale_input
from l2s_mj.planning import NEIGHBOUR_NAMES
from l2s_mj.scenes import load_scene
from l2s_mj.scenes.rig import RIG_JOINT
from l2s_mj.sensor.noises import NOISE_FREE
from l2s_mj.utilities.plugins import utility_class
from l2s_mj.utilities.registry import ORACLE

INPUT_SHAPE = MultiScaleConfig().input_shape
MAX_OBSERVATION_BYTES = 4 * 2**30  # the padded candidate observations are allocated at every step


def action_index(action) -> int:
    """The candidate index an action names: an integer scalar (or 0-d integer array), nothing else."""
    if isinstance(action, np.ndarray) and action.shape == ():
        action = action[()]
    return check_int(action, "explore task: action")


def observation_bytes(max_candidates: int, multiscale: bool) -> int:
    """Bytes of the padded per-candidate observations (poses, mask, scores, multi-scale inputs)."""
    per_candidate = 6 * 8 + 1 + 8 + (int(np.prod(INPUT_SHAPE)) * 4 if multiscale else 0)
    return max_candidates * per_candidate


class Physics(mujoco.Physics):
    """The scene's MJCF model; the rig's free joint carries the camera pose."""

    @classmethod
    def from_scene(cls, scene) -> "Physics":
        return cls.from_xml_path(str(scene.xml_path))

    def rig_position(self) -> np.ndarray:
        return self.named.data.qpos[RIG_JOINT][:3].copy()


class Explore(base.Task):
    """Greedy-exploration task over a scene's candidate viewpoints."""

    def __init__(self, config: EpisodeConfig, max_candidates: int | None = None, multiscale: bool = True,
                 scores: bool = True, random=None):
        super().__init__(random=random)
        self.config = config
        self.max_candidates = 1 + len(NEIGHBOUR_NAMES) * config.steps if max_candidates is None else \
            check_int(max_candidates, "explore task: max_candidates", 1)
        self.multiscale = check_bool(multiscale, "explore task: multiscale")
        self.scores = check_bool(scores, "explore task: scores")
        size = observation_bytes(self.max_candidates, self.multiscale)
        if size > MAX_OBSERVATION_BYTES:
            raise L2SError(
                f"explore task: {self.max_candidates} candidate slots (steps {config.steps}) need "
                f"{size / 2**30:.1f} GiB of observations per step, more than {MAX_OBSERVATION_BYTES // 2**30} GiB; "
                "use fewer steps, a smaller max_candidates or multiscale=False")
        self.explorer: Explorer | None = None
        self._reward = 0.0
        self._obs_surf = 0.0
        self._depth = np.zeros((config.camera.height, config.camera.width), dtype=np.float32)

    def _explorer(self, physics) -> Explorer:
        if self.explorer is None:
            self.explorer = Explorer(self.config, model=physics.model.ptr)
        return self.explorer

    def initialize_episode(self, physics):
        """Fresh map and candidate set, then the t = 0 measurement at the start pose."""
        explorer = self._explorer(physics)
        explorer.reset()
        self._reward = 0.0
        self._obs_surf = 0.0
        self._measure(explorer.select(), physics)
        super().initialize_episode(physics)

    def _measure(self, index: int, physics) -> None:
        explorer = self.explorer
        state = explorer.step(index)
        self._reward = state.obs_surf - self._obs_surf
        self._obs_surf = state.obs_surf
        self._depth = np.nan_to_num(state.frame.planar, nan=0.0).astype(np.float32)
        explorer.world.rig.place(physics.data.ptr, state.pose)
        physics.data.qvel[:] = 0.0
        physics.forward()
        if not explorer.done and len(explorer.candidates()) > self.max_candidates:
            raise L2SError(f"explore task: {len(explorer.candidates())} candidates exceed max_candidates "
                           f"{self.max_candidates}")

    def before_step(self, action, physics):
        index = action_index(action)
        count = len(self.explorer.candidates())
        if not 0 <= index < count:
            raise L2SError(f"explore task: action {index} is not a candidate (0..{count - 1})")
        self._measure(index, physics)

    def get_observation(self, physics):
        explorer = self.explorer
        choice = explorer.select() if self.scores and not explorer.done else 0
        poses = explorer.candidates() if not explorer.done else np.zeros((0, 6))
        count = min(len(poses), self.max_candidates)
        padded = np.zeros((self.max_candidates, 6), dtype=np.float64)
        padded[:count] = poses[:count]
        mask = np.zeros(self.max_candidates, dtype=bool)
        mask[:count] = True
        observation = collections.OrderedDict(
            depth=self._depth.copy(), candidate_poses=padded, candidate_mask=mask,
            obs_surf=np.float64(self._obs_surf))
        if self.multiscale:
            inputs = np.zeros((self.max_candidates, *INPUT_SHAPE), dtype=np.float32)
            if count:
                inputs[:count] = np.asarray(multiscale_input(explorer.map, poses[:count]), dtype=np.float32)
            observation["candidate_inputs"] = inputs
        if self.scores:
            values = np.zeros(self.max_candidates, dtype=np.float64)
            if count:
                values[:count] = np.nan_to_num(explorer.candidate_scores()[:count], nan=-np.inf, neginf=-np.inf)
            observation["candidate_scores"] = values
            observation["planner_choice"] = np.int32(choice)
        return observation

    def observation_spec(self, physics):
        spec = self.config.camera
        observation = collections.OrderedDict(
            depth=specs.Array((spec.height, spec.width), np.float32, "depth"),
            candidate_poses=specs.Array((self.max_candidates, 6), np.float64, "candidate_poses"),
            candidate_mask=specs.Array((self.max_candidates,), bool, "candidate_mask"),
            obs_surf=specs.Array((), np.float64, "obs_surf"))
        if self.multiscale:
            observation["candidate_inputs"] = specs.Array((self.max_candidates, *INPUT_SHAPE), np.float32,
                                                          "candidate_inputs")
        if self.scores:
            observation["candidate_scores"] = specs.Array((self.max_candidates,), np.float64, "candidate_scores")
            observation["planner_choice"] = specs.Array((), np.int32, "planner_choice")
        return observation

    def action_spec(self, physics):
        return specs.BoundedArray((), np.int32, minimum=0, maximum=self.max_candidates - 1, name="candidate")

    def get_reward(self, physics):
        return float(self._reward)

    def get_termination(self, physics):
        return 1.0 if self.explorer.done else None

    def close(self) -> None:
        if self.explorer is not None:
            self.explorer.close()
            self.explorer = None


class ExploreEnvironment(control.Environment):
    """``control.Environment`` that also releases the task's renderer on ``close()``."""

    def close(self):
        self.task.close()
        super().close()


def make(scene: str, utility: str = ORACLE, noise: str = NOISE_FREE, steps: int = EpisodeConfig.steps,
         seed: int = EpisodeConfig.seed, start_index: int = EpisodeConfig.start_index, camera: CameraSpec | None = None, max_candidates: int | None = None,
         multiscale: bool = True, scores: bool = True, lazy: bool = True, **episode) -> control.Environment:
    """The exploration environment of ``scene`` (episode settings as ``EpisodeConfig``)."""
    known = {f.name for f in dataclasses.fields(EpisodeConfig)} - {"scene", "utility", "steps", "seed", "noise"}
    unknown = sorted(set(episode) - known)
    if unknown:
        raise L2SError(f"explore task: unknown argument {unknown[0]!r}")
    config = EpisodeConfig(scene=scene, utility=utility, steps=steps, seed=seed, noise=noise,
                           camera=camera or CameraSpec(), start_index=start_index, lazy=lazy, **episode)
    utility_class(config.utility)

    physics = Physics.from_scene(load_scene(config.scene))
    task = Explore(config, max_candidates=max_candidates, multiscale=multiscale, scores=scores, random=seed)
    return ExploreEnvironment(physics, task, time_limit=float("inf"), n_sub_steps=1)


def greedy_action(observation) -> np.int32:
    """The greedy agent: the planner's choice, i.e. the masked argmax of the utility's candidate scores,
    or on a plateau (every candidate with the same score) the planner's tie-break."""
    return np.int32(observation["planner_choice"])
