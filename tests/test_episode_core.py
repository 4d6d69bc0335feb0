"""Episodes on the small ``default`` scene: start poses, the loop's invariants, traces, replay, CLI."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from l2s_mj.episode import EpisodeConfig, Explorer, Trace, replay_efficiency, run_episode
from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec
from l2s_mj.planning import PoseLattice
from l2s_mj.starts import GroundTruthOccupancy, start_poses

CAMERA = CameraSpec(160, 120)
STEPS = 8


def config(**overrides) -> EpisodeConfig:
    values = dict(scene="default", utility="frontier", steps=STEPS, seed=3, camera=CAMERA, rerun_mesh=False)
    values.update(overrides)
    return EpisodeConfig(**values)


@pytest.fixture(scope="module")
def scene():
    from l2s_mj.scenes import load_scene

    return load_scene("default")


@pytest.fixture(scope="module")
def frontier_trace():
    return run_episode(config())


def test_start_poses_are_free_with_free_neighbours_and_do_not_depend_on_the_utility(scene):
    poses = start_poses(scene, 6, seed=3)
    assert poses.shape == (6, 6)
    np.testing.assert_array_equal(poses, start_poses(scene, 6, seed=3))
    np.testing.assert_array_equal(poses[:2], start_poses(scene, 2, seed=3))
    assert not np.array_equal(poses, start_poses(scene, 6, seed=4))
    lattice = PoseLattice()
    keys = lattice.keys(poses)
    around = lattice.poses(np.concatenate([keys, lattice.neighbours(keys).reshape(-1, 4)]))
    assert not GroundTruthOccupancy(scene).collides(around[:, :3], 1.0).any()
    assert np.all(poses[:, 3] % 5 == 0)
    first = Explorer(config(utility="frontier"))
    second = Explorer(config(utility="random"))
    try:
        np.testing.assert_array_equal(first.start_pose, second.start_pose)
    finally:
        first.close()
        second.close()


def test_a_scene_without_free_space_has_no_start_pose():
    blocked = SimpleNamespace(name="blocked", grid_origin=np.zeros(3), voxel_size=0.4,
                              bounds_min=np.full(3, 1.0), bounds_max=np.full(3, 15.0),
                              occupied=np.ones((40, 40, 40), dtype=bool))
    with pytest.raises(L2SError, match="seed 5: found 0 of 1"):
        start_poses(blocked, 1, seed=5, max_samples=4096)


def test_episode_invariants(frontier_trace):
    trace = frontier_trace
    assert trace.poses.shape == (STEPS + 1, 6)
    assert trace.obs_surf.shape == (STEPS + 1,)
    assert np.all(np.diff(trace.obs_surf) >= -1e-9), "noise-free ObsSurf never decreases"
    assert trace.obs_surf[-1] > trace.obs_surf[0] > 0
    assert trace.efficiency == pytest.approx(trace.obs_surf.sum())
    keys = [tuple(key) for key in PoseLattice().keys(trace.poses)]
    assert max(keys.count(key) for key in keys) <= 2, "no pose is observed more than twice"
    assert trace.collisions == 0
    assert set(trace.phase_times) == {"render", "integrate", "score", "select"}
    assert all(len(times) == STEPS + 1 for times in trace.phase_times.values())
    assert trace.candidate_counts[0] == 1 and np.all(trace.candidate_counts[1:] >= 1)
    assert trace.lazy["exhaustive"] == int(trace.candidate_counts.sum())
    lattice = PoseLattice()
    visited = lattice.keys(trace.poses)
    for t in range(1, len(visited)):
        reachable = {tuple(k) for k in np.concatenate([visited[:t], lattice.neighbours(visited[:t]).reshape(-1, 4)])}
        assert tuple(visited[t]) in reachable, "each pose is a visited pose or one of their neighbours"


def test_same_seed_same_trace(frontier_trace):
    again = run_episode(config())
    np.testing.assert_array_equal(again.poses, frontier_trace.poses)
    np.testing.assert_array_equal(again.obs_surf, frontier_trace.obs_surf)
    np.testing.assert_array_equal(again.candidate_counts, frontier_trace.candidate_counts)


def test_lazy_and_exact_greedy_choose_the_same_poses_for_the_oracle():
    lazy = run_episode(config(utility="oracle", steps=4))
    exact = run_episode(config(utility="oracle", steps=4, lazy=False))
    np.testing.assert_array_equal(lazy.poses, exact.poses)
    np.testing.assert_allclose(lazy.obs_surf, exact.obs_surf)
    assert exact.lazy["saved"] == 0
    assert lazy.lazy["saved"] > 0
    assert lazy.lazy["scored"] + lazy.lazy["saved"] == exact.lazy["scored"]


def test_trace_json_round_trip_and_bad_traces(frontier_trace, tmp_path):
    text = frontier_trace.to_json()
    back = Trace.from_json(text)
    np.testing.assert_array_equal(back.poses, frontier_trace.poses)
    assert back.efficiency == pytest.approx(frontier_trace.efficiency)
    assert json.loads(text)["efficiency"] == pytest.approx(frontier_trace.efficiency)
    with pytest.raises(L2SError, match="truncated"):
        Trace.from_json(text[: len(text) // 2])
    data = json.loads(text)
    data["poses"] = data["poses"][:-1]
    with pytest.raises(L2SError, match="truncated"):
        Trace.from_json(json.dumps(data))
    data = json.loads(text)
    data["scene_fingerprint"] = "0" * 16
    with pytest.raises(L2SError, match="does not match"):
        replay_efficiency(Trace.from_json(json.dumps(data)))


def test_replay_of_a_noise_free_trace_gives_the_same_efficiency(frontier_trace):
    assert replay_efficiency(frontier_trace) == pytest.approx(frontier_trace.efficiency, rel=1e-9)


def test_noisy_episode_replays_with_ground_truth_depth():
    noisy = run_episode(config(noise="high", steps=4))
    assert noisy.noise == "high" and noisy.poses.shape == (5, 6)
    assert replay_efficiency(noisy) > 0


def test_observer_sees_every_step_with_free_neighbours():
    seen = []

    class Recorder:
        def on_step(self, state):
            seen.append((state.t, state.obs_surf, state.neighbours.copy()))
            assert state.map.collides(state.neighbours[:, :3]).sum() == 0
            assert {"camera_spec", "surface_flat", "ray_source"} <= set(state.context)

    trace = run_episode(config(steps=3), observer=Recorder())
    assert [t for t, _, _ in seen] == [0, 1, 2, 3]
    np.testing.assert_allclose([v for _, v, _ in seen], trace.obs_surf)
    assert all(n.shape[1] == 6 and len(n) <= 9 for _, _, n in seen)


@pytest.mark.parametrize("overrides, message", [
    ({"utility": "nope"}, "utility"),
    ({"scene": "no_such_scene_here"}, "no_such_scene_here"),
    ({"noise": "loud"}, "noise"),
])
def test_bad_input_is_one_clear_error(overrides, message):
    with pytest.raises(L2SError, match=message):
        run_episode(config(**overrides))


def test_cli_explore_and_replay(tmp_path, capsys):
    from l2s_mj.cli import main

    out = tmp_path / "run"
    assert main(["explore", "--scene", "default", "--utility", "frontier", "--steps", "3", "--seed", "3",
                 "--width", "160", "--height", "120", "--out", str(out), "--no-mesh"]) == 0
    stdout = capsys.readouterr().out
    assert (out / "trace.json").is_file() and (out / "run.rrd").is_file()
    report = json.loads(stdout[: stdout.rindex("}") + 1])
    assert report["collisions"] == 0 and "lazy evaluation saved" in stdout
    assert main(["replay", str(out / "trace.json"), "--depth", "ground_truth"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["efficiency"] == pytest.approx(report["efficiency"], rel=1e-9)
    truncated = tmp_path / "truncated.json"
    truncated.write_text((out / "trace.json").read_text()[:200])
    assert main(["replay", str(truncated)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(["explore", "--scene", "default", "--utility", "nope", "--out", str(tmp_path / "bad")]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["explore", "--scene", "default", "--utility", "frontier", "--noise", "loud",
                 "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()
    assert not [p for p in Path(tmp_path).iterdir() if p.name.startswith(".")]


def test_explore_command_defaults_are_the_episode_config_defaults():
    from l2s_mj.cli import build_parser

    args = build_parser().parse_args(["explore", "--scene", "default", "--utility", "frontier"])
    config, camera = EpisodeConfig(scene="default", utility="frontier"), CameraSpec()
    assert (args.steps, args.seed, args.start_index, args.noise, args.rerun_every, args.device) == (
        config.steps, config.seed, config.start_index, config.noise, config.rerun_every, config.device)
    assert args.inference_dtype == EpisodeConfig.__dataclass_fields__["inference_dtype"].default  # resolved per run
    assert (args.width, args.height, args.hfov) == (camera.width, camera.height, camera.hfov_deg)
    assert (args.planner, args.motion, args.travel_lambda) == (config.planner, config.motion, config.travel_lambda)
