"""Utility plugins: name, path and entry-point resolution, provenance, and the bad plugins."""

import hashlib
import json
import textwrap

import numpy as np
import pytest

from l2s_mj.cli import main
from l2s_mj.errors import L2SError
from l2s_mj.mapping import Grid, VoxelMap
from l2s_mj.utilities import make_utility
from l2s_mj.utilities.plugins import PluginUtility, provenance, resolve_utility

BAD_PLUGINS = '''
import numpy as np
from l2s_mj.utilities import Utility

class Good(Utility):
    def _score(self, voxel_map, poses):
        return poses[:, 0] * 0.0 + 1.0

class WrongCount(Utility):
    def _score(self, voxel_map, poses):
        return np.ones(len(poses) + 1)

class WrongShape(Utility):
    def score(self, voxel_map, poses):
        return np.ones((len(poses), 2))
    def _score(self, voxel_map, poses):
        return np.ones(len(poses))

class NaNs(Utility):
    def _score(self, voxel_map, poses):
        return np.full(len(poses), np.nan)

class Infinite(Utility):
    def _score(self, voxel_map, poses):
        return np.full(len(poses), np.inf)

class Raises(Utility):
    def _score(self, voxel_map, poses):
        raise ZeroDivisionError("division by zero in my code")

class RaisesOnInit(Utility):
    def __init__(self, seed=0):
        raise RuntimeError("no licence")
    def _score(self, voxel_map, poses):
        return np.zeros(len(poses))

class Abstract(Utility):
    pass

class NotAUtility:
    def score(self, voxel_map, poses):
        return np.zeros(len(poses))

def a_function(voxel_map, poses):
    return np.zeros(len(poses))
'''


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    """A module ``bad_plugins`` on sys.path with good and bad utilities; and one that cannot import."""
    (tmp_path / "bad_plugins.py").write_text(BAD_PLUGINS)
    (tmp_path / "broken_plugin.py").write_text("import numpy as np\nimport a_package_that_is_not_installed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path / "bad_plugins.py"


@pytest.fixture
def tiny_map():
    return VoxelMap(Grid((0.0, 0.0, 0.0), (10, 10, 5), 0.4))


POSES = np.array([[1.0, 1.0, 1.0, 0.0, 0.0, 0.0], [2.0, 1.0, 1.0, 90.0, 0.0, 0.0]])


def test_a_registry_name_is_built_in_and_a_path_is_a_plugin(plugin_module, tiny_map):
    assert not resolve_utility("frontier").plugin
    resolved = resolve_utility("bad_plugins:Good")
    assert resolved.plugin and resolved.cls.__name__ == "Good"
    utility = make_utility("bad_plugins:Good", seed=3)
    assert isinstance(utility, PluginUtility) and utility.name == "bad_plugins:Good"
    assert np.array_equal(utility.score(tiny_map, POSES), [1.0, 1.0])
    assert utility.score(tiny_map, np.zeros((0, 6))).shape == (0,)
    record = provenance(resolved)
    assert record["distribution"] is None and record["class"] == "bad_plugins:Good"
    assert record["module_sha256"] == hashlib.sha256(plugin_module.read_bytes()).hexdigest()


@pytest.mark.parametrize("spec, message", [
    ("broken_plugin:Anything", "cannot import module 'broken_plugin' (ModuleNotFoundError"),
    ("no_such_module_here:X", "cannot import module 'no_such_module_here'"),
    ("bad_plugins:Missing", "has no attribute 'Missing'"),
    ("bad_plugins:NotAUtility", "is not a subclass of l2s_mj.utilities.Utility"),
    ("bad_plugins:a_function", "is not a subclass of l2s_mj.utilities.Utility"),
    ("bad_plugins:Abstract", "is abstract"),
    ("bad_plugins:", "expected 'package.module:Class'"),
    ("bad_plugins:RaisesOnInit", "construction raised RuntimeError: no licence"),
    ("no_such_utility", "unknown name 'no_such_utility'"),
])
def test_a_plugin_that_cannot_be_made_is_one_line_naming_it(plugin_module, spec, message):
    with pytest.raises(L2SError, match="'" + spec.split(":")[0]) as caught:
        make_utility(spec, seed=0)
    assert message in str(caught.value) and "\n" not in str(caught.value)


@pytest.mark.parametrize("spec, message", [
    ("bad_plugins:WrongCount", "returned 3 scores for 2 poses"),
    ("bad_plugins:WrongShape", "returned scores of shape [2, 2] for 2 poses"),
    ("bad_plugins:NaNs", "returned 2 NaN or infinite scores of 2"),
    ("bad_plugins:Infinite", "returned 2 NaN or infinite scores of 2"),
    ("bad_plugins:Raises", "score raised ZeroDivisionError: division by zero in my code"),
])
def test_bad_scores_are_one_line_naming_the_plugin(plugin_module, tiny_map, spec, message):
    utility = make_utility(spec)
    with pytest.raises(L2SError) as caught:
        utility.score(tiny_map, POSES)
    assert str(caught.value).startswith(f"utility plugin '{spec}': ") and message in str(caught.value)


@pytest.mark.parametrize("spec", ["bad_plugins:NaNs", "broken_plugin:X", "bad_plugins:NotAUtility"])
def test_explore_with_a_bad_plugin_exits_2_with_one_line(plugin_module, tmp_path, capsys, spec):
    out = tmp_path / "run"
    code = main(["explore", "--scene", "default", "--utility", spec, "--steps", "2", "--width", "80",
                 "--height", "60", "--out", str(out)])
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert code == 2 and len(errors) == 1 and f"utility plugin '{spec}'" in errors[0]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".run")]


def test_a_benchmark_records_the_failed_episodes_and_keeps_the_others(plugin_module, tmp_path, capsys):
    config = tmp_path / "plugins.toml"
    config.write_text(textwrap.dedent('''
        name = "plugins"
        scenes = ["default"]
        utilities = ["oracle", "bad_plugins:Raises", "bad_plugins:Good"]
        episodes = 1
        rerun = false
        episode = {steps = 2, camera = {width = 80, height = 60}}
    '''))
    out = tmp_path / "out"
    assert main(["bench", "--config", str(config), "--out", str(out), "--workers", "1", "--quiet", "--json"]) == 2
    captured = capsys.readouterr()
    assert "1 episodes failed" in captured.err and "bad_plugins:Raises" in captured.err
    results = json.loads((out / "results.json").read_text())
    (failed,) = results["failed_episodes"]
    assert failed["utility"] == "bad_plugins:Raises" and "ZeroDivisionError" in failed["failed"]
    assert set(results["efficiency"]["default"]) == {"oracle", "bad_plugins:Good"}
    assert results["utilities"]["bad_plugins:Good"]["plugin"] is True
    assert "Failed episodes" in (out / "report.md").read_text()
    assert not (out / "episodes" / "default" / "bad_plugins:Raises" / "0" / "result.json").exists()


def test_a_config_naming_a_plugin_that_does_not_import_is_refused(plugin_module, tmp_path, capsys):
    config = tmp_path / "broken.toml"
    config.write_text('name = "b"\nscenes = ["default"]\nutilities = ["oracle", "broken_plugin:X"]\n')
    assert main(["bench", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    assert "utility plugin 'broken_plugin:X': cannot import" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_datagen_accepts_a_plugin_policy_but_no_other_builtin(plugin_module):
    from l2s_mj.learning.datagen import DatagenConfig

    assert DatagenConfig(scene="default", samples=1, policy="bad_plugins:Good").policy == "bad_plugins:Good"
    with pytest.raises(L2SError, match="unknown --policy 'frontier'"):
        DatagenConfig(scene="default", samples=1, policy="frontier")
    with pytest.raises(L2SError, match="utility plugin 'bad_plugins:NotAUtility'"):
        DatagenConfig(scene="default", samples=1, policy="bad_plugins:NotAUtility")


def test_tasks_load_runs_a_plugin_like_the_episode_loop(plugin_module):
    import tasks
    from l2s_mj.episode import EpisodeConfig, run_episode
    from l2s_mj.geometry import CameraSpec
    from l2s_mj_tasks.explore import greedy_action

    camera = CameraSpec(64, 48)
    env = tasks.load("default", utility="bad_plugins:Good", steps=2, seed=2, camera=camera, rerun_mesh=False)
    try:
        step = env.reset()
        while not step.last():
            step = env.step(greedy_action(step.observation))
        poses = list(env.task.explorer.poses)
    finally:
        env.close()
    trace = run_episode(EpisodeConfig(scene="default", utility="bad_plugins:Good", steps=2, seed=2, camera=camera,
                                      rerun_mesh=False))
    assert np.array_equal(np.asarray(poses), trace.poses)
