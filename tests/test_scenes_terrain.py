"""Natural terrain scenes: a tiny one builds (terrain, rocks, hulls, surface voxels), an episode runs
on it, and parameters that leave nothing to observe are one clear error."""

import json

import mujoco
import numpy as np
import pytest

from l2s_mj.episode import EpisodeConfig, run_episode
from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec
from l2s_mj.scenes import SCENE_NAMES, build_scene, read_scene
from l2s_mj.scenes.build import build_recipe
from l2s_mj.scenes.terrain import terrain_small


@pytest.fixture(scope="module")
def tiny_terrain(tmp_path_factory):
    root = tmp_path_factory.mktemp("terrain")
    return read_scene(build_scene("terrain_small", root / "terrain_small", size=40.0, cache_dir=root / "cache"))


def test_terrain_scenes_are_in_the_catalogue():
    assert {"terrain_small", "terrain_medium"} <= set(SCENE_NAMES)


def test_tiny_terrain_builds_with_rocks_hulls_and_a_height_field(tiny_terrain):
    meta = tiny_terrain.meta
    assert meta["ground"] == "terrain" and meta["options"]["generator"] == "terrain_small"
    kinds = {row["kind"] for row in meta["parts"]}
    assert "cliff" in kinds and "boulder" in kinds
    assert meta["counts"]["hulls"] >= len(meta["parts"])
    model = mujoco.MjModel.from_xml_path(str(tiny_terrain.xml_path))
    assert model.nhfield == 1
    # surface voxels are the rocks', above the terrain's lowest point, inside the solid occupancy
    assert len(tiny_terrain.surface_voxels) > 500
    assert tiny_terrain.occupied[tuple(tiny_terrain.surface_voxels.T)].all()
    heights = tiny_terrain.voxel_centres(tiny_terrain.surface_voxels)[:, 2]
    assert heights.max() > 5.0


def test_terrain_is_deterministic_from_its_seed():
    a, b, c = terrain_small(seed=1, size=40.0), terrain_small(seed=1, size=40.0), terrain_small(seed=2, size=40.0)
    assert [p.name for p in a.parts] == [p.name for p in b.parts]
    assert all(np.array_equal(p.vertices, q.vertices) for p, q in zip(a.parts, b.parts))
    assert np.array_equal(a.terrain.vertices, b.terrain.vertices)
    assert not np.array_equal(a.terrain.vertices, c.terrain.vertices)


def test_an_episode_runs_on_terrain(tiny_terrain):
    trace = run_episode(EpisodeConfig(scene=str(tiny_terrain.dir), utility="frontier", steps=4, seed=1,
                                      camera=CameraSpec(96, 72), starts="informative", rerun_mesh=False))
    assert len(trace.poses) == 5 and trace.obs_surf[-1] > trace.obs_surf[0] > 0
    assert trace.collisions == 0


@pytest.mark.parametrize("parameters, message", [
    ({"cliffs_per_ha": 0, "formations_per_ha": 0, "boulders_per_ha": 0}, "no admissible start"),
    ({"relief": -1.0}, "relief"),
    ({"boulders_per_ha": float("nan")}, "boulders_per_ha"),
])
def test_terrain_parameters_that_leave_no_admissible_start_are_one_error(tmp_path, parameters, message):
    with pytest.raises(L2SError, match=message) as error:
        build_recipe(terrain_small(size=40.0, **parameters), tmp_path / "bad", cache_dir=tmp_path / "cache")
    assert "\n" not in str(error.value)
    assert not (tmp_path / "bad").exists()


def test_cli_build_of_terrain_reports_and_too_small_is_exit_2(tmp_path, capsys):
    from l2s_mj.cli import main

    assert main(["scenes", "build", "terrain_small", "--size", "10", "--out", str(tmp_path / "t")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "t").exists()
    assert main(["scenes", "build", "terrain_small", "--size", "30", "--quiet", "--out", str(tmp_path / "t")]) == 0
    assert json.loads((tmp_path / "t" / "scene.json").read_text())["ground"] == "terrain"
