"""Every file read is checked at the door, waits and work are bounded, options are checked (issue 29):
one L2SError line naming the file or option and what to do."""

import json
import pickle
import shutil
import time

import numpy as np
import pytest

from l2s_mj import starts
from l2s_mj.cli import main
from l2s_mj.errors import L2SError
from l2s_mj.executor import Executor, local_cores, probe_ray_address
from l2s_mj.scenes import load_scene, read_scene, scene_model
from l2s_mj.scenes.build import BuildOptions
from l2s_mj.scenes.importer import SLOW_HULLS, load_mesh_parts, slow_scene_warning
from l2s_mj.scenes.mesh import Part


def _truncate(path, size):
    path.write_bytes(path.read_bytes()[:size])


BREAKS = {
    "scene.xml truncated": (lambda d: _truncate(d / "scene.xml", 300), "scene.xml is truncated or not XML"),
    "scene.xml empty": (lambda d: (d / "scene.xml").write_bytes(b""), "scene.xml is empty"),
    "scene.xml garbage": (lambda d: (d / "scene.xml").write_bytes(bytes(range(256)) * 4), "scene.xml is truncated"),
    "a mesh missing": (lambda d: (d / "assets" / "building_000.obj").unlink(), "mesh assets/building_000.obj"),
    "a texture missing": (lambda d: (d / "assets" / "sky.png").unlink(), "texture assets/sky.png"),
    "scene.json truncated": (lambda d: _truncate(d / "scene.json", 100), "scene.json is truncated or not JSON"),
    "surface_voxels.npz truncated": (lambda d: _truncate(d / "surface_voxels.npz", 1000),
                                     "surface_voxels.npz is truncated"),
}


@pytest.fixture
def scene_dir(tmp_path):
    target = tmp_path / "scene"
    shutil.copytree(load_scene("default").dir, target)
    return target


@pytest.mark.parametrize("how", list(BREAKS))
def test_a_broken_scene_folder_is_one_line_naming_the_file_and_the_rebuild(how, scene_dir):
    damage, message = BREAKS[how]
    damage(scene_dir)
    with pytest.raises(L2SError, match="rebuild it with `l2s scenes build") as error:
        read_scene(scene_dir)
    assert message in str(error.value)


def test_a_scene_xml_mujoco_refuses_is_one_line(scene_dir):
    scene = read_scene(scene_dir)
    (scene_dir / "scene.xml").write_text("<mujoco><worldbody><geom type='nonsense'/></worldbody></mujoco>")
    with pytest.raises(L2SError, match="scene.xml does not load in MuJoCo"):
        scene_model(scene)


def test_explore_on_a_broken_scene_exits_2_with_one_line(scene_dir, tmp_path, capsys):
    (scene_dir / "assets" / "sky.png").unlink()
    assert main(["explore", "--scene", str(scene_dir), "--utility", "frontier", "--out", str(tmp_path / "run")]) == 2
    assert "texture assets/sky.png, which is missing" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_manifest_start_inside_a_solid_is_named(scene_dir, capsys):
    scene = read_scene(scene_dir)
    manifest = json.loads((scene_dir / "starts.json").read_text())
    solid = np.argwhere(scene.occupied[:, :, 8:])[0] + [0, 0, 8]
    manifest["poses"][3][:3] = scene.voxel_centres(solid).tolist()
    (scene_dir / "starts.json").write_text(json.dumps(manifest))
    assert main(["starts", "show", "--scene", str(scene_dir)]) == 2
    assert "start 3 at" in capsys.readouterr().err
    with pytest.raises(L2SError, match="in collision with the scene"):
        starts.scene_manifest(scene)


def test_configs_datasets_checkpoints_and_meshes_are_checked_at_the_door(tmp_path):
    from l2s_mj.benchmark import load_config
    from l2s_mj.learning.cities import CitiesConfig
    from l2s_mj.learning.dataset import DatasetManifest
    from l2s_mj.scorenet import load_checkpoint

    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)))
    with pytest.raises(L2SError, match="not a text file"):
        load_config(str(binary))
    bench = tmp_path / "bench.toml"
    bench.write_text('name = "tiny"\nscenes = ["default"]\n')
    with pytest.raises(L2SError, match=r"no \[cities\] table"):
        CitiesConfig.from_toml(bench)
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "manifest.json").write_text('{"format": "l2s-data')
    with pytest.raises(L2SError, match="truncated or not JSON.*generate it again with `l2s datagen"):
        DatasetManifest.load(tmp_path / "data")
    (tmp_path / "evil.pt").write_bytes(pickle.dumps(Exception("not a tensor")))
    with pytest.raises(L2SError, match="refused, it holds Python objects besides tensors"):
        load_checkpoint(tmp_path / "evil.pt")
    (tmp_path / "binary.obj").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(L2SError, match="binary data in a .obj file"):
        load_mesh_parts(tmp_path / "binary.obj")


def test_options_are_checked_before_any_work():
    from l2s_mj.scenes.catalogue import scene_recipe
    from l2s_mj.scenes.scene import build_scene
    from l2s_mj.utilities.learned import check_device

    with pytest.raises(L2SError, match="--hull-time-limit must be > 0"):
        BuildOptions(hull_time_limit=-1.0)
    with pytest.raises(L2SError, match="--voxel-size must be > 0"):
        BuildOptions(voxel_size=0.0)
    with pytest.raises(L2SError, match="--seed must be between 0"):
        scene_recipe("default", seed=-1)
    started = time.perf_counter()
    with pytest.raises(L2SError, match="exceeds the voxel budget"):
        build_scene("default", "/nonexistent/never", size=1e9)
    assert time.perf_counter() - started < 5
    with pytest.raises(L2SError, match="device 'cuda:7'"):
        check_device("cuda:7")
    with pytest.raises(L2SError, match="min surface|--min-surface between 1 and"):
        starts.make_manifest(load_scene("default"), min_surface=100_000_000)


def test_a_ray_address_where_nothing_listens_is_refused_at_once():
    started = time.perf_counter()
    with pytest.raises(L2SError, match="nothing answers at the Ray address '127.0.0.1:9'"):
        probe_ray_address("127.0.0.1:9", "bench")
    assert time.perf_counter() - started < 15


def test_workers_are_capped_at_the_cores(capsys):
    with Executor(max, workers=local_cores() + 50, label="datagen") as executor:
        assert executor.workers == local_cores()
    assert f"--workers {local_cores() + 50} is more than the {local_cores()} cores here" in capsys.readouterr().err


def test_a_start_draw_that_cannot_finish_stops_early(monkeypatch):
    monkeypatch.setattr(starts, "PROJECTION_DRAWS", 3)
    monkeypatch.setattr(starts, "MAX_FIRST_VIEWS", 6)
    scene = load_scene("default")
    with pytest.raises(L2SError, match="among 3 collision-free draws.*lower --min-surface"):
        starts.informative_starts(scene, 50, 0, min_surface=50_000)


def test_import_warns_of_a_mesh_that_makes_slow_episodes():
    rng = np.random.default_rng(0)
    triangles = rng.uniform(0, 50, (SLOW_HULLS, 1, 3)) + rng.uniform(0, 0.3, (SLOW_HULLS, 3, 3))
    soup = Part("soup", "part", triangles.reshape(-1, 3), np.arange(3 * SLOW_HULLS).reshape(-1, 3), "facade_0")
    warning = slow_scene_warning("soup", [soup])
    assert f"{SLOW_HULLS:,} separate pieces" in warning and "--crop" in warning and "s to load" in warning
    box = Part("box", "part", triangles[0], np.array([[0, 1, 2]]), "facade_0")
    assert slow_scene_warning("box", [box]) is None
