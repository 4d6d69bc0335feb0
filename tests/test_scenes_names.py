"""One name resolution: an imported scene's name works at every entry point like a catalogue
name, and a name that means two scenes is a clear error."""

import json
import os
import shutil

import pytest
import trimesh

from l2s_mj.cli import main
from l2s_mj.errors import L2SError
from l2s_mj.scenes import SCENES_ROOT, import_scene, load_scene, resolve_scene, scene_directory

NAME = f"test_import_{os.getpid()}"


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """A small imported scene under scenes_mjcf/NAME, removed afterwards."""
    folder = tmp_path_factory.mktemp("mesh")
    scene_graph = trimesh.Scene()
    for k in range(3):
        box = trimesh.creation.box([6.0, 5.0, 8.0 + 3 * k])
        box.apply_translation([12.0 * k, 0.0, 4.0 + 1.5 * k])
        scene_graph.add_geometry(box, node_name=f"block{k}")
    scene_graph.export(str(folder / "blocks.glb"))
    try:
        yield import_scene(folder / "blocks.glb", NAME, cache_dir=folder / "cache")
    finally:
        shutil.rmtree(SCENES_ROOT / NAME, ignore_errors=True)


def test_load_scene_and_scene_directory(imported):
    assert resolve_scene(NAME) == ("imported", SCENES_ROOT / NAME)
    assert scene_directory(NAME) == SCENES_ROOT / NAME == imported
    assert load_scene(NAME).name == NAME
    with pytest.raises(L2SError, match=f"known scenes: .*{NAME}"):
        load_scene("atlantis")


def test_cli_explore_and_scenes_list(imported, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["explore", "--scene", NAME, "--utility", "frontier", "--steps", "2", "--width", "64", "--height", "48",
                 "--out", str(out), "--no-mesh"]) == 0
    stdout = capsys.readouterr().out
    assert json.loads(stdout[: stdout.rindex("}") + 1])["collisions"] == 0
    assert main(["scenes", "list"]) == 0
    assert f"{NAME}: {SCENES_ROOT / NAME}" in capsys.readouterr().out


def test_cli_sensor_check(imported, capsys):
    assert main(["sensor", "check", "--scene", NAME, "--poses", "1", "--resolution", "64x48", "--noise", "low",
                 "--json"]) in (0, 1)
    assert NAME in capsys.readouterr().out


def test_cli_datagen(imported, tmp_path):
    assert main(["datagen", "--scene", NAME, "--samples", "1", "--steps", "2", "--episodes", "1", "--width", "64",
                 "--height", "48", "--workers", "1", "--quiet", "--out", str(tmp_path / "data")]) == 0


def test_bench_config_and_digest(imported):
    from l2s_mj.benchmark.config import parse_config
    from l2s_mj.benchmark.digests import scene_digest

    config = parse_config({"name": "x", "scenes": [NAME], "utilities": ["oracle"], "episodes": 1})
    assert config.scenes == (NAME,) and len(scene_digest(NAME)) == 64
    with pytest.raises(L2SError, match="^config config: unknown scene 'atlantis'"):
        parse_config({"name": "x", "scenes": ["atlantis"], "utilities": ["oracle"], "episodes": 1})


def test_tasks_load(imported):
    import tasks
    from l2s_mj.geometry import CameraSpec

    env = tasks.load(NAME, steps=2, utility="frontier", camera=CameraSpec(64, 48), rerun_mesh=False)
    try:
        assert env.reset().observation["candidate_mask"].any()
    finally:
        env.close()


def test_a_name_that_means_two_scenes_is_an_error(imported, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shutil.copytree(imported, tmp_path / NAME)
    for entry in (load_scene, resolve_scene):
        with pytest.raises(L2SError, match=f"scene name '{NAME}' is ambiguous"):
            entry(NAME)
    assert load_scene(f"./{NAME}").dir.resolve() == (tmp_path / NAME).resolve()
    from l2s_mj.benchmark.config import parse_config

    with pytest.raises(L2SError, match="ambiguous"):
        parse_config({"name": "x", "scenes": [NAME], "utilities": ["oracle"], "episodes": 1})
    shutil.copytree(imported, tmp_path / "default")
    with pytest.raises(L2SError, match="scene name 'default' is ambiguous: the catalogue scene 'default' and the folder"):
        load_scene("default")
