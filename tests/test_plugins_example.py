"""The worked example package: installed (no network) into a temporary target, found through its
entry point, and run through ``l2s bench`` with the same numbers as the class registered in-tree."""

import importlib
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from l2s_mj.benchmark import run_benchmark
from l2s_mj.benchmark.config import parse_config
from l2s_mj.geometry import CameraSpec
from l2s_mj.mapping import Grid, VoxelMap
from l2s_mj.utilities import UTILITIES, make_utility
from l2s_mj.utilities.plugins import ENTRY_POINT_GROUP, provenance, resolve_utility

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my_utility"
CLASS_PATH = "my_utility.utility:UnknownAheadUtility"
TINY = {"name": "example", "scenes": ["default"], "episodes": 1, "episode": {"steps": 3, "camera": {"width": 80, "height": 60}},
        "rerun": False}


@pytest.fixture(scope="module")
def installed_example(tmp_path_factory):
    """``pip install`` of examples/my_utility into a temporary folder put on sys.path (offline: no
    index, no build isolation; the project's venv has setuptools)."""
    source = tmp_path_factory.mktemp("source") / "my_utility"
    shutil.copytree(EXAMPLE, source)  # the build writes its egg-info beside the sources, not in the checkout
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-index", "--no-deps",
                    "--no-build-isolation", "--target", str(target), str(source)],
                   check=True, capture_output=True, timeout=300)
    sys.path.insert(0, str(target))
    importlib.invalidate_caches()
    yield target
    sys.path.remove(str(target))
    for name in [name for name in sys.modules if name == "my_utility" or name.startswith("my_utility.")]:
        del sys.modules[name]


def test_the_example_resolves_through_its_entry_point(installed_example):
    names = [ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)]
    assert "unknown_ahead" in names
    resolved = resolve_utility("unknown_ahead")
    assert resolved.plugin and resolved.cls.__module__ == "my_utility.utility"
    record = provenance(resolved)
    assert (record["distribution"], record["version"]) == ("l2s-my-utility", "0.1.0")
    assert record["module_file"] == "my_utility/utility.py"  # relative to its distribution: no machine path
    tiny_map = VoxelMap(Grid((0.0, 0.0, 0.0), (20, 20, 8), 0.4))
    poses = np.array([[4.0, 4.0, 1.6, 0.0, 0.0, 0.0], [4.0, 4.0, 1.6, 90.0, 0.0, 0.0]])
    by_name = make_utility("unknown_ahead", camera_spec=CameraSpec(80, 60))
    by_path = make_utility(CLASS_PATH, camera_spec=CameraSpec(80, 60))
    scores = by_name.score(tiny_map, poses)
    assert np.array_equal(scores, by_path.score(tiny_map, poses)) and np.all(scores > 0)
    assert by_name.rescore_batch == 8


def test_the_example_through_l2s_bench_matches_the_class_registered_in_tree(installed_example, tmp_path,
                                                                             monkeypatch):
    config = tmp_path / "example.toml"
    lines = [f"{key} = {json.dumps(value).lower() if isinstance(value, bool) else json.dumps(value)}"
             for key, value in TINY.items() if key != "episode"]
    episode = ["[episode]", "steps = 3", "camera = {width = 80, height = 60}"]
    config.write_text("\n".join(lines + ['utilities = ["oracle", "unknown_ahead"]'] + episode) + "\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(installed_example), str(ROOT)]))
    out = tmp_path / "plugin"
    done = subprocess.run([sys.executable, "-m", "l2s_mj", "bench", "--config", str(config), "--out", str(out),
                           "--workers", "1", "--quiet", "--json"], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    plugin = json.loads((out / "results.json").read_text())
    assert plugin["utilities"]["unknown_ahead"]["distribution"] == "l2s-my-utility"
    assert not plugin["failed_episodes"]

    monkeypatch.setitem(UTILITIES, "unknown_ahead_in_tree", CLASS_PATH)
    in_tree = run_benchmark(parse_config(dict(TINY, utilities=["oracle", "unknown_ahead_in_tree"])),
                            tmp_path / "in_tree", workers=1, show_progress=False)
    plugin_cell = plugin["efficiency"]["default"]["unknown_ahead"]
    in_tree_cell = in_tree["efficiency"]["default"]["unknown_ahead_in_tree"]
    assert plugin_cell["mean"] == in_tree_cell["mean"] > 0
    assert plugin_cell["normalised"] == in_tree_cell["normalised"]
    assert in_tree["utilities"]["unknown_ahead_in_tree"]["plugin"] is False
