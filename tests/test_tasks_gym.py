"""The Gymnasium environment l2s_mj/Explore-v0: Gymnasium's checker, and the same episode as the
dm_control task for one seed and one action sequence."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import l2s_mj_tasks  # noqa: E402  (registers the id)
from l2s_mj.errors import L2SError  # noqa: E402
from l2s_mj.geometry import CameraSpec  # noqa: E402
from l2s_mj_tasks.explore import greedy_action  # noqa: E402

CAMERA = CameraSpec(64, 48)
STEPS = 3
SETTINGS = dict(utility="frontier", noise="none", steps=STEPS, seed=2, camera=CAMERA, rerun_mesh=False)


def make_gym(**kwargs):
    return gymnasium.make(l2s_mj_tasks.GYM_ID, scene="default", **(SETTINGS | kwargs))


def test_gymnasiums_checker_passes():
    from gymnasium.utils.env_checker import check_env

    env = make_gym()
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_the_gym_episode_is_the_dm_control_episode():
    dm_env = l2s_mj_tasks.load("default", **SETTINGS)
    actions, dm_curve, dm_poses = [], [], []
    try:
        timestep = dm_env.reset()
        while not timestep.last():
            actions.append(greedy_action(timestep.observation))
            dm_poses.append(timestep.observation["candidate_poses"][actions[-1]])
            timestep = dm_env.step(actions[-1])
            dm_curve.append(float(timestep.observation["obs_surf"]))
    finally:
        dm_env.close()
    env = make_gym()
    try:
        observation, info = env.reset()
        first = info["obs_surf"]
        rewards, curve, poses = [], [], []
        for action in actions:
            assert np.array_equal(info["action_mask"], observation["action_mask"]) and info["planner_choice"] == action
            poses.append(observation["candidate_poses"][action])
            observation, reward, terminated, truncated, info = env.step(int(action))
            rewards.append(reward)
            curve.append(info["obs_surf"])
        assert terminated and not truncated
    finally:
        env.close()
    assert curve == dm_curve
    assert rewards == list(np.diff([first, *dm_curve]))
    assert np.allclose(poses, np.asarray(dm_poses, dtype=np.float32))
    assert observation["candidate_inputs"].shape == (1 + 9 * STEPS, 6, 8, 16, 16)


def test_an_action_outside_the_mask_moves_nothing_and_reset_seeds_the_episode():
    env = make_gym()
    try:
        observation, _ = env.reset(seed=5)
        assert env.unwrapped.dm_env.task.config.seed == 5
        masked = int(np.flatnonzero(observation["action_mask"] == 0)[0])
        after, reward, terminated, truncated, info = env.step(masked)
        assert (reward, terminated, truncated, info["invalid_action"]) == (0.0, False, False, True)
        assert np.array_equal(after["candidate_poses"], observation["candidate_poses"])
        observation, _ = env.reset(options={"start_index": 1})
        assert env.unwrapped.dm_env.task.config.start_index == 1
        with pytest.raises(L2SError, match="unknown reset option"):
            env.reset(options={"flight": 1})
    finally:
        env.close()
