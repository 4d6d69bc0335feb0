"""Moving actors (l2s_mj.scenes.actors, l2s_mj.episode.dynamics) on a tiny flat scene with one
building: they move as specified and repeat per seed, stay on the street network, are seen by
depth and segmentation but are never ground-truth surface, block the rig's collision test where
they are, and mask_dynamic removes their pixels; bad settings are one clear error."""

import numpy as np
import pytest
import shapely

from l2s_mj.episode import EpisodeConfig, Trace, World, replay_efficiency, run_episode
from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.scenes import read_scene
from l2s_mj.scenes.actors import (
    PEDESTRIAN_CLEARANCE_M,
    PEDESTRIAN_SPEED_MPS,
    VEHICLE_SPEED_MPS,
    ActorSet,
    ActorSettings,
    StreetNetwork,
)
from l2s_mj.scenes.build import build_recipe
from l2s_mj.scenes.procedural import _building, _recipe

CAMERA = CameraSpec(80, 60)
# a vehicle driving along y = -12 between x = -8 and x = 8 at 8 m/s: at x = -8 at t = 0, x = 0 at t = 1 s
VEHICLE_PATH = {"kind": "vehicle", "speed": 8.0, "waypoints": [[-8.0, -12.0], [8.0, -12.0]]}
VEHICLE = {"paths": [VEHICLE_PATH], "step_seconds": 0.5}


@pytest.fixture(scope="module")
def street_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("streets")
    rng = np.random.default_rng(0)
    recipe = _recipe("streets", [_building(rng, 0, shapely.box(2.0, 2.0, 16.0, 16.0), 12.0)], 40.0, 0, "one building")
    return read_scene(build_recipe(recipe, root / "streets", cache_dir=root / "cache"))


def config(scene, **overrides):
    values = dict(scene=str(scene.dir), utility="frontier", steps=3, seed=1, camera=CAMERA, starts="uniform",
                  rerun_mesh=False, actors={"pedestrians": 4, "vehicles": 2, "step_seconds": 0.5, "seed": 3})
    return EpisodeConfig(**(values | overrides))


def test_actors_move_at_their_speed_on_the_street_network_and_repeat_per_seed(street_scene):
    settings = ActorSettings(pedestrians=5, vehicles=3, step_seconds=0.5, seed=7)
    actors, again = ActorSet(street_scene, settings), ActorSet(street_scene, settings)
    other = ActorSet(street_scene, ActorSettings(pedestrians=5, vehicles=3, step_seconds=0.5, seed=8))
    network = StreetNetwork(street_scene)
    assert len(actors) == 8 and [a.kind for a in actors.actors] == ["pedestrian"] * 5 + ["vehicle"] * 3
    steps = [actors.poses(actors.time_of_step(t)) for t in range(20)]
    for t, (positions, quats) in enumerate(steps):
        again_positions, again_quats = again.poses(again.time_of_step(t))
        assert np.array_equal(positions, again_positions) and np.array_equal(quats, again_quats)
        assert np.allclose(np.linalg.norm(quats, axis=1), 1.0)
        assert (network.clearance_at(positions[:, :2]) >= PEDESTRIAN_CLEARANCE_M - 0.5).all()
    assert not np.array_equal(other.poses(0.0)[0], steps[0][0])
    for k, actor in enumerate(actors.actors):
        low, high = PEDESTRIAN_SPEED_MPS if actor.kind == "pedestrian" else VEHICLE_SPEED_MPS
        assert low <= actor.speed <= high
        moved = np.linalg.norm(np.diff([p[k, :2] for p, _ in steps], axis=0), axis=1)
        assert (moved <= actor.speed * 0.5 + 1e-9).all() and moved.sum() > 0.5 * actor.speed * 0.5 * 19


def test_a_path_actor_is_where_its_speed_puts_it(street_scene):
    actors = ActorSet(street_scene, ActorSettings(paths=[VEHICLE_PATH]))
    for time_s, x in ((0.0, -8.0), (1.0, 0.0), (2.0, 8.0), (3.0, 0.0)):
        position, quat = actors.poses(time_s)
        assert position[0, :2] == pytest.approx([x, -12.0]) and position[0, 2] == pytest.approx(0.75)


def test_actors_are_seen_by_depth_stereo_and_segmentation_but_are_not_surface(street_scene):
    world = World(config(street_scene, actors=VEHICLE))
    static = World(config(street_scene, actors=None))
    try:
        assert np.array_equal(world.surface_flat, static.surface_flat)
        world.reset_map(np.zeros(6))
        pose = np.array([-16.0, -12.0, 1.5, 0.0, 0.0, 0.0])
        world.set_step(2)  # t = 1 s (0.5 s per step): the vehicle's centre at (0, -12), 16 m ahead
        frame, _, _ = world.measure(pose, 2)
        pixels = world.dynamics.actor_pixels(world.sensor.camera, pose)
        assert pixels.sum() > 20
        assert np.nanmedian(frame.planar[pixels]) == pytest.approx(16.0 - 2.25, abs=0.3)
        static_frame, _, _ = static.measure(pose, 2)
        assert (np.isnan(static_frame.planar[pixels]) | (static_frame.planar[pixels] > 16.0)).all()
        left, _ = world.sensor.camera.render_stereo(Pose.from_array(pose))
        static_left, _ = static.sensor.camera.render_stereo(Pose.from_array(pose))
        changed = np.abs(left.astype(int) - static_left.astype(int)).sum(axis=-1) > 30
        assert changed[pixels].mean() > 0.5 and changed[~pixels].mean() < 0.1
    finally:
        world.close()
        static.close()


def test_actors_block_the_collision_test_where_they_are(street_scene):
    world = World(config(street_scene, actors=VEHICLE))
    try:
        at_vehicle = np.array([0.0, -12.0, 1.0, 0.0, 0.0, 0.0])
        world.set_step(2)
        assert world.rig.contacts(at_vehicle) > 0
        world.set_step(4)  # t = 2 s: the vehicle is at x = 8
        assert world.rig.contacts(at_vehicle) == 0
        assert world.rig.contacts(np.array([8.0, -12.0, 1.0, 0.0, 0.0, 0.0])) > 0
    finally:
        world.close()


def test_mask_dynamic_removes_the_actors_pixels(street_scene):
    world = World(config(street_scene, actors=VEHICLE, mask_dynamic=True))
    try:
        world.reset_map(np.zeros(6))
        pose = np.array([-16.0, -12.0, 1.5, 0.0, 0.0, 0.0])
        world.set_step(2)
        frame, rays, _ = world.measure(pose, 2)
        pixels = world.dynamics.actor_pixels(world.sensor.camera, pose)
        assert pixels.sum() > 20
        assert np.isnan(frame.planar[pixels]).all() and frame.dropped[pixels].all() and not frame.no_return[pixels].any()
        assert np.isfinite(frame.planar[~pixels & ~frame.no_return]).all()
        world.integrate(rays)
        assert world.wrongly_occupied()["voxels"] == 0
    finally:
        world.close()


def test_unmasked_actors_leave_wrongly_occupied_voxels_and_masking_removes_them(street_scene):
    pose = np.array([-16.0, -12.0, 1.5, 0.0, 0.0, 0.0])
    counts = {}
    for mask in (False, True):
        world = World(config(street_scene, actors=VEHICLE, mask_dynamic=mask))
        try:
            world.reset_map(pose)
            for step in (2, 2):
                world.set_step(step)
                world.integrate(world.measure(pose, step)[1])
            counts[mask] = world.wrongly_occupied()
        finally:
            world.close()
    assert counts[False]["voxels"] > 0 and counts[False]["confident_voxels"] > 0
    assert counts[True]["voxels"] == 0


def test_same_seed_same_trace_with_actors(street_scene):
    first, second = run_episode(config(street_scene)), run_episode(config(street_scene))
    assert np.array_equal(first.poses, second.poses) and np.array_equal(first.obs_surf, second.obs_surf)
    assert first.config["actors"]["pedestrians"] == 4 and first.wrongly_occupied == second.wrongly_occupied
    assert replay_efficiency(Trace.from_json(first.to_json())) == pytest.approx(first.efficiency, rel=1e-12)


def test_actors_off_by_default_change_nothing(street_scene):
    plain = run_episode(config(street_scene, actors=None))
    zero = run_episode(config(street_scene, actors={"pedestrians": 0}))
    assert plain.config["actors"] is None and plain.config["mask_dynamic"] is False
    assert np.array_equal(plain.poses, zero.poses) and np.array_equal(plain.obs_surf, zero.obs_surf)


@pytest.mark.parametrize("actors, message", [
    ({"pedestrians": -1}, "pedestrians"),
    ({"vehicles": 65}, "vehicles"),
    ({"pedestrians": 2.5}, "pedestrians"),
    ({"pedestrian_speed": [0.5, 1.5]}, "pedestrian_speed"),
    ({"vehicle_speed": [6.0, 30.0]}, "vehicle_speed"),
    ({"vehicle_speed": [9.0, 6.0]}, "vehicle_speed"),
    ({"step_seconds": 0.0}, "step_seconds"),
    ({"crowd": 3}, "unknown setting 'crowd'"),
    ({"paths": [{"kind": "vehicle", "speed": 20.0, "waypoints": [[-8, -12], [8, -12]]}]}, "speed"),
    ({"paths": [{"kind": "bicycle", "speed": 5.0, "waypoints": [[-8, -12], [8, -12]]}]}, "kind"),
    ({"paths": [{"kind": "pedestrian", "speed": 1.2, "waypoints": [[-8, -12]]}]}, "waypoints"),
    ({"paths": [{"kind": "pedestrian", "speed": 1.2, "waypoints": [[-8, 9], [9, 9]]}]}, "leaves the street network"),
    ({"paths": [{"kind": "vehicle", "speed": 6.0, "waypoints": [[-8, -12], [-8, 40]]}]}, "leaves the street network"),
])
def test_bad_actor_settings_are_one_clear_error(street_scene, actors, message):
    with pytest.raises(L2SError, match=message) as error:
        World(config(street_scene, actors=actors))
    assert "\n" not in str(error.value)


def test_actors_need_the_render_backend(street_scene):
    with pytest.raises(L2SError, match="render_backend"):
        config(street_scene, render_backend="raycast")


def test_actors_need_a_street_network(tmp_path):
    from l2s_mj.scenes import build_scene

    terrain = read_scene(build_scene("terrain_small", tmp_path / "t", size=30.0, cache_dir=tmp_path / "cache"))
    with pytest.raises(L2SError, match="no street network"):
        ActorSet(terrain, ActorSettings(pedestrians=1))


def test_bench_config_with_bad_actors_is_exit_2(tmp_path, capsys):
    from l2s_mj.cli import main

    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\nscenes = ["default"]\nutilities = ["oracle"]\n'
                    '[episode]\nactors = {pedestrians = 3, vehicle_speed = [5.0, 40.0]}\n')
    assert main(["bench", "--config", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "vehicle_speed" in err
    assert not (tmp_path / "out").exists()


def test_the_rerun_recording_logs_the_actors_at_every_step(street_scene, tmp_path):
    import re
    import subprocess
    import sys
    from pathlib import Path

    path = tmp_path / "run.rrd"
    run_episode(config(street_scene, rerun_path=str(path)))
    rerun = Path(sys.executable).with_name("rerun")
    printed = subprocess.run([str(rerun), "rrd", "print", str(path)], capture_output=True, text=True, timeout=120).stdout
    rows = [int(n) for n in re.findall(r"with (\d+) rows? \([^)]*\) - /world/actors - data columns: \[Boxes3D:centers", printed)]
    assert sum(rows) == 4  # steps 0..3
