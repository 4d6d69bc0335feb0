"""Where named scenes live: scenes_mjcf/ in a checkout, $L2S_MJ_HOME/scenes (or the per-user data
folder) otherwise; a catalogue scene is built there once, with its committed start manifest."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from l2s_mj.scenes import folders

ROOT = Path(__file__).resolve().parents[1]

BUILD_ONCE = textwrap.dedent("""
    import sys
    from l2s_mj.scenes import scene
    built = scene.build_scene
    def counted(*args, **kwargs):
        with open(sys.argv[1], "a") as log:
            log.write("build\\n")
        return built(*args, **kwargs)
    scene.build_scene = counted
    print(scene.scene_directory("default"))
""")


def test_the_scene_folder_is_the_checkouts_unless_the_home_variable_names_one(monkeypatch, tmp_path):
    monkeypatch.delenv(folders.HOME_VARIABLE, raising=False)
    assert folders.scenes_root() == ROOT / "scenes_mjcf" == folders.CHECKOUT_SCENES
    assert folders.catalogue_source() == ROOT / "scenes_mjcf"
    monkeypatch.setenv(folders.HOME_VARIABLE, str(tmp_path / "home"))
    assert folders.scenes_root() == tmp_path / "home" / "scenes"
    monkeypatch.delenv(folders.HOME_VARIABLE)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    assert folders.data_home() == tmp_path / "data" / "l2s-mj"


def test_two_processes_build_a_catalogue_scene_once_with_its_committed_manifest(tmp_path):
    env = dict(os.environ, L2S_MJ_HOME=str(tmp_path / "home"), PYTHONPATH=str(ROOT))
    log = tmp_path / "builds.log"
    runs = [subprocess.Popen([sys.executable, "-c", BUILD_ONCE, str(log)], env=env, cwd=tmp_path,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [run.communicate(timeout=300) for run in runs]
    assert [run.returncode for run in runs] == [0, 0], [err[-500:] for _, err in outputs]
    folder = tmp_path / "home" / "scenes" / "default"
    assert {out.strip() for out, _ in outputs} == {str(folder)}
    assert log.read_text() == "build\n"
    for name in folders.CATALOGUE_FILES:
        assert (folder / name).read_bytes() == (ROOT / "scenes_mjcf" / "default" / name).read_bytes()
    assert json.loads((folder / "scene.json").read_text())["name"] == "default"
    assert not [path.name for path in folder.parent.iterdir() if path.name.endswith((".tmp", ".old"))]


def test_a_data_folder_that_cannot_be_written_is_one_line_and_exit_2(tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the data folder should be\n")
    env = dict(os.environ, L2S_MJ_HOME=str(blocker), PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-m", "l2s_mj", "explore", "--scene", "default", "--utility", "frontier",
                           "--steps", "1", "--out", str(tmp_path / "run")], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "cannot create its lock" in done.stderr
    assert blocker.read_text().startswith("a file") and not (tmp_path / "run").exists()
