"""Beyond greedy: free-space travel paths, motion modes, lookahead, the planner registry, and the
benchmark's variants (issue 18)."""

import gc
import json
import weakref

import numpy as np
import pytest

import tasks
from l2s_mj.benchmark import run_benchmark
from l2s_mj.benchmark.config import parse_config
from l2s_mj.episode import EpisodeConfig, Trace, run_episode
from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Rays
from l2s_mj.mapping import Grid, VoxelMap
from l2s_mj.mapping.kernels import FREE, OCCUPIED
from l2s_mj.planning import PathFinder, PoseLattice, make_planner, map_rays, planner_class, sample_path
from l2s_mj_tasks.explore import greedy_action

CAMERA = CameraSpec(80, 60)


def free_map(shape=(100, 100, 30)):
    voxel_map = VoxelMap(Grid((0.0, 0.0, 0.0), shape, 0.4))
    voxel_map._states[:] = FREE
    return voxel_map


def test_a_wall_forces_a_detour_and_the_path_stays_in_free_space():
    voxel_map = free_map()
    voxel_map._states[48:52, 0:80, :] = OCCUPIED  # a wall x in [19.2, 20.8) m, y < 32 m, every height
    travel = PathFinder(lambda: voxel_map, box_m=1.0).travel(np.array([10, 10, 5, 0, 0, 0.0]),
                                                              np.array([30, 10, 5, 90, 0, 0.0]))
    assert travel.reachable and travel.turn_deg == 90.0
    assert np.allclose(travel.points[0], [10, 10, 5]) and np.allclose(travel.points[-1], [30, 10, 5])
    assert 2 * np.hypot(10.0, 22.5) <= travel.length_m <= 70.0  # around the wall's end at y = 32 m
    samples = sample_path(travel.points, 0.2)
    assert not voxel_map.collides(samples, size=1.0).any()
    assert travel.cost_m > travel.length_m  # the 90 deg turn costs distance too


def test_a_straight_free_path_is_the_straight_line_and_unknown_space_blocks():
    voxel_map = free_map()
    finder = PathFinder(lambda: voxel_map, box_m=1.0)
    straight = finder.travel(np.array([10, 10, 5, 0, 0, 0.0]), np.array([20, 10, 5, 0, 0, 0.0]))
    assert straight.length_m == pytest.approx(10.0, abs=1e-9)
    voxel_map._states[48:52, :, :] = 0  # an unknown slab across the whole grid
    assert not finder.travel(np.array([10, 10, 5, 0, 0, 0.0]), np.array([30, 10, 5, 0, 0, 0.0])).reachable


def test_a_map_trial_restores_every_array_exactly():
    voxel_map = VoxelMap(Grid((0.0, 0.0, 0.0), (60, 50, 40), 0.4))
    rng = np.random.default_rng(0)

    def rays(origin):
        directions = rng.normal(size=(400, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        return Rays(np.array(origin), directions, rng.uniform(1, 30, 400), rng.random(400) < 0.2)

    voxel_map.integrate(rays([12.0, 10.0, 8.0]))
    arrays = lambda: [voxel_map.logodds, voxel_map.obs_count, voxel_map.states(), voxel_map.occlusion_distance,  # noqa: E731
                      *voxel_map.level(1), *voxel_map.level(3)]
    before = [array.copy() for array in arrays()]
    with voxel_map.trial(rays([11.0, 12.0, 7.0])) as result:
        assert len(result.flat) > 0 and not np.array_equal(before[1], voxel_map.obs_count)
    assert all(np.array_equal(a, b) for a, b in zip(before, arrays()))


def test_map_rays_pass_unknown_space_and_stop_at_the_first_occupied_voxel():
    voxel_map = free_map()
    voxel_map._states[40:50, :, :] = 0  # unknown space from x = 16 m to 20 m
    voxel_map._states[60:, :, :] = OCCUPIED  # a wall from x = 24 m
    rays = map_rays(voxel_map, CameraSpec(8, 6, 60.0), np.array([10.0, 20.0, 6.0, 0.0, 0.0, 0.0]), 1)
    centre = np.argmax(rays.directions[:, 0])
    assert not rays.no_return[centre] and rays.ranges[centre] == pytest.approx(14.0, abs=0.25)


def run(**kwargs):
    values = dict(scene="default", utility="frontier", steps=8, camera=CAMERA, rerun_mesh=False)
    values.update(kwargs)
    return run_episode(EpisodeConfig(**values))


def test_lookahead_of_depth_one_and_cost_aware_with_lambda_zero_are_greedy():
    greedy = run()
    for variant in (run(planner="lookahead", lookahead_depth=1), run(motion="cost_aware", travel_lambda=0.0)):
        assert np.array_equal(variant.poses, greedy.poses)
        assert np.array_equal(variant.obs_surf, greedy.obs_surf)


def test_local_motion_only_visits_neighbours_and_its_paths_are_free():
    trace = run(motion="local", steps=12)
    lattice = PoseLattice()
    fallbacks = set(trace.lazy["fallback_steps"])
    for step in range(1, len(trace.poses)):
        if step in fallbacks:
            continue
        neighbours = lattice.neighbours(lattice.keys(trace.poses[step - 1]))[0]
        same = np.array_equal(lattice.keys(trace.poses[step])[0], lattice.keys(trace.poses[step - 1])[0])
        assert same or any(np.array_equal(key, lattice.keys(trace.poses[step])[0]) for key in neighbours), step
    assert trace.path_collision_steps == [] and not np.isnan(trace.travel_m).any()
    assert trace.travel_m[0] == 0.0 and np.all(trace.travel_m[1:] <= 2 * 2.5 + 1e-9)


def test_cost_aware_travels_less_than_teleport_and_traces_keep_the_moves(tmp_path):
    teleport, cost_aware = run(steps=15), run(steps=15, motion="cost_aware", travel_lambda=0.5)
    assert cost_aware.path_length_m < teleport.path_length_m
    assert cost_aware.path_collision_steps == []
    path = tmp_path / "trace.json"
    path.write_text(cost_aware.to_json())
    loaded = Trace.load(path)
    assert np.array_equal(loaded.travel_m, cost_aware.travel_m) and loaded.config["motion"] == "cost_aware"


def _episode_map_after_close():
    from l2s_mj.episode import Explorer

    explorer = Explorer(EpisodeConfig(scene="default", utility="frontier", steps=2, camera=CAMERA,
                                      planner="lookahead", motion="cost_aware", rerun_mesh=False))
    explorer.reset()
    while not explorer.done:
        explorer.step(explorer.select())
    voxel_map = weakref.ref(explorer.map)
    explorer.close()
    return voxel_map


def test_a_finished_episode_frees_its_map_without_a_garbage_collection():
    _episode_map_after_close()  # first: numba compiles its kernels (a cold cache holds on to frames)
    gc.disable()
    try:
        assert _episode_map_after_close()() is None
    finally:
        gc.enable()


def test_lookahead_runs_for_oracle_and_map_only_utilities():
    for utility in ("oracle", "frontier"):
        trace = run(utility=utility, planner="lookahead", lookahead_beam=2, steps=5)
        assert len(trace.poses) == 6 and trace.obs_surf[-1] > 0


class EarliestPlanner:
    pass


def test_planner_plugins_resolve_and_a_non_planner_is_refused():
    assert planner_class("planner_plugin:FirstCandidatePlanner").__name__ == "FirstCandidatePlanner"
    trace = run(planner="planner_plugin:FirstCandidatePlanner", steps=4)
    assert np.array_equal(trace.poses[1], trace.poses[0])  # the first candidate: the start itself
    with pytest.raises(L2SError, match="is not a subclass of l2s_mj.planning.GreedySelector"):
        make_planner("test_beyond:EarliestPlanner", lambda poses: np.zeros(len(poses)))


@pytest.mark.parametrize("settings, message", [
    ({"planner": "nope"}, "planner: unknown name 'nope'"),
    ({"motion": "fly"}, "motion mode 'fly': unknown"),
    ({"travel_lambda": -0.1}, "travel_lambda must be >= 0"),
    ({"planner": "lookahead", "lookahead_depth": 0}, "lookahead_depth must be >= 1"),
    ({"planner": "lookahead", "lookahead_budget": 10}, "cannot be met by depth 2 with beam 3"),
])
def test_bad_planner_settings_are_one_line(settings, message):
    with pytest.raises(L2SError, match=message):
        EpisodeConfig(scene="default", utility="frontier", **settings)


def test_the_dm_env_task_takes_a_planner():
    env = tasks.load("default", utility="frontier", steps=3, camera=CAMERA, rerun_mesh=False, motion="local",
                     planner="lookahead", lookahead_beam=2)
    timestep = env.reset()
    while not timestep.last():
        timestep = env.step(greedy_action(timestep.observation))
    assert env.task.explorer.trace().config["motion"] == "local"


def test_bench_variants_report_paths_and_compare_with_teleport(tmp_path):
    raw = {"name": "beyond_tiny", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 2,
           "episode": {"steps": 6, "camera": {"width": 80, "height": 60}, "lookahead_beam": 2}, "rerun": False,
           "variants": ["greedy/local", "greedy/cost_aware", "lookahead/teleport"], "variant_utilities": ["frontier"]}
    results = run_benchmark(parse_config(raw), tmp_path / "bench", workers=1, show_progress=False)
    assert results["episodes_total"] == 2 * 2 + 2 * 3
    assert results["efficiency"]["default"]["frontier"]["episodes"] == 2  # the paper's tables: greedy/teleport only
    cells = results["beyond"]["default"]["frontier"]
    assert set(cells) == {"greedy/teleport", "greedy/local", "greedy/cost_aware", "lookahead/teleport"}
    for variant in ("greedy/local", "greedy/cost_aware"):
        assert cells[variant]["path_collisions"] == 0 and cells[variant]["path_m"]["episodes"] == 2
        assert cells[variant]["vs_teleport"]["coverage_auc_difference"]["episodes"] == 2
    report = (tmp_path / "bench" / "report.md").read_text()
    assert "## Beyond greedy" in report and (tmp_path / "bench" / "coverage_distance_default.png").is_file()
    stored = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert stored["beyond"] == json.loads(json.dumps(results["beyond"]))


@pytest.mark.parametrize("raw, message", [
    ({"variants": ["greedy/fly"]}, "must be 'planner/motion'"),
    ({"variants": ["nope/local"]}, "planner: unknown name 'nope'"),
    ({"variants": ["greedy/teleport"]}, "leave out 'greedy/teleport'"),
    ({"variants": ["lookahead/teleport"], "episode": {"lookahead_budget": 3}}, "cannot be met"),
    ({"variants": ["greedy/local"], "episode": {"travel_lambda": -1}}, "travel_lambda must be >= 0"),
])
def test_bad_variant_configs_are_refused(raw, message):
    base = {"name": "bad", "scenes": ["default"], "utilities": ["oracle", "frontier"]}
    with pytest.raises(L2SError, match=message):
        parse_config(base | raw)


def test_a_variant_setting_changes_only_the_keys_of_the_variants_that_read_it():
    from l2s_mj.benchmark.jobs import EpisodeJob

    base = {"name": "keys", "scenes": ["default"], "utilities": ["oracle", "frontier"],
            "variants": ["greedy/local", "greedy/cost_aware", "lookahead/teleport"]}
    jobs = {variant: EpisodeJob("default", "frontier", 0, variant=variant)
            for variant in ("greedy/teleport", "greedy/local", "greedy/cost_aware", "lookahead/teleport")}

    def keys(**changes):
        config = parse_config(base | {"episode": changes})
        return {variant: job.key(config) for variant, job in jobs.items()}

    before, new_lambda, new_depth = keys(), keys(travel_lambda=0.1), keys(lookahead_depth=3)
    assert {v for v in jobs if new_lambda[v] != before[v]} == {"greedy/cost_aware"}
    assert {v for v in jobs if new_depth[v] != before[v]} == {"lookahead/teleport"}
