"""A new utility, scene source or planner is one file plus one registry line (the noise kind's
test is ``test_sensor_camera.test_a_new_noise_kind_is_one_registry_entry``); the ray utility
template of docs/EXTENDING.md is such a file."""

import re
import textwrap
from pathlib import Path

import numpy as np
from test_utilities_scores import FOUR_PARALLEL_RAYS, LOOK_BACK, LOOK_X, ONE_RAY, corridor_map

from l2s_mj.cli import main
from l2s_mj.episode import EpisodeConfig, run_episode
from l2s_mj.geometry import CameraSpec
from l2s_mj.planning.registry import PLANNERS
from l2s_mj.scenes import folders, load_scene, resolve_scene
from l2s_mj.scenes.catalogue import SOURCES
from l2s_mj.utilities import UTILITIES, make_utility
from l2s_mj.utilities.plugins import resolve_utility

CAMERA = CameraSpec(64, 48)
EXTENDING = Path(__file__).resolve().parents[1] / "docs" / "EXTENDING.md"

SCENE_SOURCE = '''
import numpy as np
import shapely

from l2s_mj.scenes.build import SceneRecipe
from l2s_mj.scenes.shapes import make_part, prism


def tower(seed: int = 0, size: float = 30.0) -> SceneRecipe:
    piece = prism(shapely.box(-3.0, -3.0, 3.0, 3.0), 0.0, 12.0 + seed)
    half = size / 2
    return SceneRecipe("tower", [make_part("tower", "building", "facade_0", piece)],
                       np.array([-half, -half]), np.array([half, half]), seed=seed)
'''

UTILITY = '''
import numpy as np

from l2s_mj.utilities import Utility


class HeightUtility(Utility):
    def _score(self, voxel_map, poses):
        return poses[:, 2].copy()
'''


def _module(tmp_path, monkeypatch, name: str, text: str):
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(tmp_path))
    return __import__(name)


def test_a_scene_source_is_one_file_and_one_registry_line(tmp_path, monkeypatch):
    source = _module(tmp_path, monkeypatch, "tower_source", SCENE_SOURCE)
    monkeypatch.setattr(folders, "SCENES_ROOT", tmp_path / "scenes")
    monkeypatch.setitem(SOURCES, "tower", source.tower)
    assert main(["scenes", "build", "tower", "--seed", "2", "--quiet"]) == 0
    assert resolve_scene("tower") == ("catalogue", tmp_path / "scenes" / "tower")
    scene = load_scene("tower")
    assert scene.meta["seed"] == 2 and len(scene.surface_voxels) > 0
    assert scene.surface_voxels[:, 2].max() * scene.voxel_size >= 13.0


def test_a_utility_is_one_file_and_one_registry_line(tmp_path, monkeypatch):
    _module(tmp_path, monkeypatch, "height_utility", UTILITY)
    monkeypatch.setitem(UTILITIES, "height", "height_utility:HeightUtility")
    utility = make_utility("height", camera_spec=CAMERA, seed=0)
    assert not resolve_utility("height").plugin and utility.name == "height"
    poses = np.array([[0.0, 0.0, 3.0, 0.0, 0.0, 0.0], [0.0, 0.0, 5.0, 90.0, 0.0, 0.0]])
    assert utility.score(None, poses).tolist() == [3.0, 5.0]


def test_a_planner_is_one_file_and_one_registry_line(monkeypatch):
    monkeypatch.setitem(PLANNERS, "first", "planner_plugin:FirstCandidatePlanner")
    values = dict(scene="default", utility="frontier", steps=4, camera=CAMERA, rerun_mesh=False)
    first = run_episode(EpisodeConfig(**values, planner="first"))
    greedy = run_episode(EpisodeConfig(**values))
    assert len(first.poses) == len(greedy.poses) == 5
    assert np.array_equal(first.poses[0], greedy.poses[0]) and not np.array_equal(first.poses, greedy.poses)


def test_the_ray_utility_template_of_extending_is_one_file_and_one_registry_line(tmp_path, monkeypatch):
    blocks = re.findall(r"^```python\n(.*?)^```", EXTENDING.read_text(), flags=re.S | re.M)
    template = next(block for block in blocks if "(RayUtility)" in block)
    _module(tmp_path, monkeypatch, "unknown_along_rays", template)
    monkeypatch.setitem(UTILITIES, "unknown_along_rays", "unknown_along_rays:UnknownAlongRays")

    def score(spec, poses):
        return make_utility("unknown_along_rays", camera_spec=spec, stride=1).score(corridor_map(), poses).tolist()

    # the corridor's unknown voxels 0-6 up to the occupied voxel 7; looking back, only the ray's own voxel
    assert score(ONE_RAY, LOOK_X) == [7.0] and score(ONE_RAY, LOOK_BACK) == [1.0]
    assert score(FOUR_PARALLEL_RAYS, LOOK_X) == [28.0]  # every ray counts its own (frontier: distinct, 7)
