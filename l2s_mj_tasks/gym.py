"""The exploration task as a Gymnasium environment, ``l2s_mj/Explore-v0`` (optional extra ``[gym]``).

    import gymnasium, l2s_mj_tasks            # importing l2s_mj_tasks registers the id
    env = gymnasium.make("l2s_mj/Explore-v0", scene="default", steps=50, seed=0)

It runs the dm_control task of ``l2s_mj_tasks.explore`` underneath, so one seed and one action
sequence give the same episode (poses, ObsSurf, trace) as ``tasks.load``. Action: ``Discrete(N)``,
the index of a candidate view among ``N = max_candidates`` slots; the candidates of the step are
the first slots, ``action_mask`` (in the observation and in ``info``) marks them. An action
outside the mask moves nothing, gives reward 0, does not count as a step and sets
``info["invalid_action"]``. Observation (a ``Dict``): ``candidate_inputs`` [N, 6, 8, 16, 16] (the
ConvNet's multi-scale occupancy and uncertainty grids of each candidate, in [0, 1], zeros in
unused slots), ``candidate_poses`` [N, 6] (x, y, z, yaw, pitch, roll), ``action_mask`` [N],
``depth`` [H, W] (metres, 0 = no return) and ``obs_surf`` (the surface voxels observed so far).
Reward: the ObsSurf gain of the step. The episode terminates after ``steps`` moves.
``reset(seed=S)`` makes S the episode seed (noise, random utility); ``reset()`` repeats the
current one; ``options={"start_index": I}`` picks the start of the scene's manifest.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from l2s_mj.errors import L2SError, check_int
from l2s_mj_tasks import explore

RESET_OPTIONS = ("start_index",)


class ExploreEnv(gymnasium.Env):
    """Greedy next-best-view exploration of one scene: pick a candidate, earn its ObsSurf gain."""

    metadata = {"render_modes": []}

    def __init__(self, scene: str, seed: int = explore.EpisodeConfig.seed, **task):
        self._scene, self._task = scene, task
        self._episode_seed = seed
        self._dm = explore.make(scene, seed=seed, **task)
        inner = self._dm.task
        slots, spec = inner.max_candidates, inner.config.camera
        if not inner.multiscale:
            raise L2SError("gymnasium explore: multiscale must stay on (the candidates' grids are the observation)")
        self.action_space = spaces.Discrete(slots)
        self.observation_space = spaces.Dict({
            "candidate_inputs": spaces.Box(0.0, 1.0, (slots, *explore.INPUT_SHAPE), np.float32),
            "candidate_poses": spaces.Box(-np.inf, np.inf, (slots, 6), np.float32),
            "action_mask": spaces.MultiBinary(slots),
            "depth": spaces.Box(0.0, np.inf, (spec.height, spec.width), np.float32),
            "obs_surf": spaces.Box(0.0, np.inf, (), np.float32),
        })
        self._last = None

    @property
    def dm_env(self):
        """The dm_control environment underneath (its task holds the ``Explorer``)."""
        return self._dm

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise L2SError(f"gymnasium explore: unknown reset option {unknown[0]!r} (known: {', '.join(RESET_OPTIONS)})")
        if "start_index" in options:
            self._task["start_index"] = check_int(options["start_index"], "gymnasium explore: start_index", 0)
        if seed is not None or options:
            self._episode_seed = self._episode_seed if seed is None else check_int(seed, "gymnasium explore: seed", 0)
            self._dm.close()
            self._dm = explore.make(self._scene, seed=self._episode_seed, **self._task)
        self._last = self._dm.reset().observation
        return self._observation(), self._info()

    def step(self, action):
        index = explore.action_index(action)
        mask = self._last["candidate_mask"]
        if not (0 <= index < len(mask) and mask[index]):
            return self._observation(), 0.0, False, False, self._info(invalid_action=True)
        timestep = self._dm.step(np.int32(index))
        self._last = timestep.observation
        return self._observation(), float(timestep.reward), bool(timestep.last()), False, self._info()

    def _observation(self) -> dict:
        last = self._last
        return {
            "candidate_inputs": last["candidate_inputs"].copy(),
            "candidate_poses": last["candidate_poses"].astype(np.float32),
            "action_mask": last["candidate_mask"].astype(np.int8),
            "depth": last["depth"].copy(),
            "obs_surf": np.asarray(last["obs_surf"], dtype=np.float32),
        }

    def _info(self, invalid_action: bool = False) -> dict:
        info = {"action_mask": self._last["candidate_mask"].astype(np.int8), "obs_surf": float(self._last["obs_surf"]),
                "invalid_action": invalid_action}
        if "planner_choice" in self._last:
            info["planner_choice"] = int(self._last["planner_choice"])
        return info

    def close(self):
        if self._dm is not None:
            self._dm.close()
            self._dm = None
        super().close()
