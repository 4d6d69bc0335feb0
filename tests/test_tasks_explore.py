"""The dm_control exploration task: dm_env conformance and agreement with ``l2s explore``."""

import dm_env
import numpy as np
import pytest
from absl.testing import absltest
from dm_control.rl import control
from dm_env import test_utils

import tasks
from l2s_mj.episode import EpisodeConfig, run_episode
from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec
from l2s_mj_tasks.explore import greedy_action

CAMERA = CameraSpec(64, 48)
STEPS = 3


def make_env(**kwargs):
    values = dict(utility="frontier", noise="none", steps=STEPS, seed=2, camera=CAMERA, rerun_mesh=False)
    values.update(kwargs)
    return tasks.load("default", **values)


class ExploreEnvironmentTest(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return make_env()

    def make_action_sequence(self):
        for _ in range(2 * STEPS + 3):
            yield np.int32(0)


def test_load_returns_a_control_environment_with_masked_candidates():
    env = make_env()
    try:
        assert isinstance(env, control.Environment)
        first = env.reset()
        assert first.step_type is dm_env.StepType.FIRST
        observation = first.observation
        assert observation["depth"].shape == (CAMERA.height, CAMERA.width)
        assert observation["candidate_inputs"].shape == (1 + 9 * STEPS, 6, 8, 16, 16)
        count = int(observation["candidate_mask"].sum())
        assert 1 <= count <= 10
        assert not observation["candidate_poses"][count:].any()
        assert observation["obs_surf"] > 0
        step = env.step(greedy_action(observation))
        chosen = observation["candidate_poses"][greedy_action(observation)]
        np.testing.assert_allclose(env.physics.rig_position(), chosen[:3])
        assert step.reward == pytest.approx(step.observation["obs_surf"] - observation["obs_surf"])
        with pytest.raises(L2SError, match="not a candidate"):
            env.step(np.int32(1 + 9 * STEPS - 1))
    finally:
        env.close()


def test_greedy_agent_reproduces_the_explore_curve():
    trace = run_episode(EpisodeConfig(scene="default", utility="frontier", steps=STEPS, seed=2, camera=CAMERA,
                                      rerun_mesh=False))
    env = make_env(multiscale=False)
    try:
        timestep = env.reset()
        curve = [float(timestep.observation["obs_surf"])]
        while not timestep.last():
            timestep = env.step(greedy_action(timestep.observation))
            curve.append(float(timestep.observation["obs_surf"]))
    finally:
        env.close()
    np.testing.assert_allclose(curve, trace.obs_surf, rtol=0, atol=1e-9)


def test_unknown_task_is_an_error():
    with pytest.raises(L2SError, match="unknown"):
        tasks.load("default", task="fly")


def test_the_checkouts_tasks_folder_names_the_installed_package():
    import tasks.explore

    import l2s_mj_tasks

    assert tasks.load is l2s_mj_tasks.load and tasks.explore is l2s_mj_tasks.explore
