"""Installed use: the wheel, installed into a new virtual environment (offline: no index, no
dependencies fetched; the project venv's packages are reused through a .pth file), works from an
empty folder with no checkout in sight: scenes list, an explore with the example plugin found by
its entry point, a tiny bench with the checkout's numbers, the dm_control task."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from bench_toml import config_toml

from l2s_mj.benchmark import run_benchmark
from l2s_mj.benchmark.config import parse_config

ROOT = Path(__file__).resolve().parents[1]
TINY = {"name": "tiny_wheel", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 2, "rerun": False,
        "episode": {"steps": 3, "camera": {"width": 80, "height": 60}}}

pytestmark = pytest.mark.installed


def _run(command, cwd, env, timeout=600):
    done = subprocess.run([str(part) for part in command], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert done.returncode == 0, f"{command}: {done.stderr[-2000:]}"
    return done.stdout


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """A new venv holding the built wheel and the example plugin; its interpreter and environment."""
    base = tmp_path_factory.mktemp("installed")
    wheels, source = base / "wheels", base / "my_utility"
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "--no-index",
          "-w", wheels, ROOT], ROOT, os.environ, timeout=300)
    _run([sys.executable, "-m", "venv", "--without-pip", base / "venv"], base, os.environ)
    python = base / "venv" / "bin" / "python"
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], base,
                     os.environ).strip())
    (site / "project_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    shutil.copytree(ROOT / "examples" / "my_utility", source)  # its build writes beside the sources
    env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env |= {"L2S_MJ_HOME": str(base / "home"), "PYTHONNOUSERSITE": "1"}
    for target in (*wheels.glob("l2s_mj-*.whl"), source):
        _run([python, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", "--no-build-isolation", target],
             base, env, timeout=300)
    work = base / "empty"
    work.mkdir()
    return python, env, work


def test_the_wheel_works_from_an_empty_folder_with_the_checkouts_numbers(venv, tmp_path):
    python, env, work = venv
    l2s = python.parent / "l2s"
    missing = subprocess.run([python, "-c", "import tasks"], cwd=work, env=env, capture_output=True, text=True)
    assert "No module named 'tasks'" in missing.stderr  # no generic top-level name in site-packages

    listing = _run([l2s, "scenes", "list"], work, env)
    assert "default: not built" in listing and "osm_munich" in listing

    _run([l2s, "explore", "--scene", "default", "--utility", "unknown_ahead", "--steps", "2", "--width", "80",
          "--height", "60", "--out", "explored"], work, env)
    trace = json.loads((work / "explored" / "trace.json").read_text())
    assert trace["utility"] == "unknown_ahead" and len(trace["obs_surf"]) == 3
    home_scene = Path(env["L2S_MJ_HOME"]) / "scenes" / "default"
    assert (home_scene / "scene.xml").is_file()
    assert (home_scene / "starts.json").read_bytes() == (ROOT / "scenes_mjcf" / "default" / "starts.json").read_bytes()

    (work / "tiny.toml").write_text(config_toml(TINY))
    _run([l2s, "bench", "--config", "tiny.toml", "--out", "installed", "--workers", "1", "--quiet"], work, env)
    checkout = run_benchmark(parse_config(dict(TINY)), tmp_path / "checkout", show_progress=False)["episodes"]
    installed = json.loads((work / "installed" / "results.json").read_text())["episodes"]
    rows = {(row["utility"], row["start_index"]): (row["key"], row["obs_surf"]) for row in checkout}
    assert {(row["utility"], row["start_index"]): (row["key"], row["obs_surf"]) for row in installed} == rows

    task = _run([python, "-c", "import l2s_mj, l2s_mj_tasks; from l2s_mj.geometry import CameraSpec; "
                 "env = l2s_mj_tasks.load('default', steps=2, camera=CameraSpec(80, 60), multiscale=False); "
                 "step = env.reset(); print(l2s_mj.__file__, l2s_mj_tasks.__file__, "
                 "int(step.observation['candidate_mask'].sum()))"], work, env).split()
    assert all(str(ROOT) not in path and "site-packages" in path for path in task[:2]) and int(task[2]) > 0
    assert sorted(path.name for path in work.iterdir()) == ["explored", "installed", "tiny.toml"]


QUICKSTART = ROOT / "docs" / "QUICKSTART.md"
TINY_SIZES = ((r"--steps \d+", "--steps 2"), (r"\bsteps = \d+", "steps = 2"), (r"\bsteps=\d+", "steps=2"),
              (r"\bepisodes = \d+", "episodes = 2"), (r"\bwidth = \d+", "width = 80"), (r"\bheight = \d+", "height = 60"))


def _blocks(language: str) -> list[str]:
    import re

    text = QUICKSTART.read_text()
    blocks = re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.S | re.M)
    for pattern, tiny in TINY_SIZES:
        blocks = [re.sub(pattern, tiny, block) for block in blocks]
    return blocks


def test_every_quickstart_command_runs_from_an_empty_folder(venv, tmp_path):
    python, env, _ = venv
    work = tmp_path / "quickstart"
    work.mkdir()
    wheel = next((python.parents[2] / "wheels").glob("l2s_mj-*.whl"))
    shutil.copy(wheel, work)
    env = env | {"PATH": f"{python.parent}{os.pathsep}{env['PATH']}"}
    offline_pip = 'pip() { python -m pip "$@" --no-index --no-deps --quiet; }\n'  # the wheel's deps are there
    commands = _blocks("bash")
    assert len(commands) == 4 and "pip install l2s_mj-" in commands[0]
    (work / "quickstart.sh").write_text("set -euo pipefail\n" + offline_pip + "\n".join(commands))
    done = subprocess.run(["bash", "quickstart.sh"], cwd=work, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "stored episodes of results/small reused" in done.stderr and "UnknownAlongView minus each utility" in done.stdout
    added = json.loads((work / "results" / "small_mine" / "results.json").read_text())
    assert added["episodes_run"] == 4 and "my_utilities.unknown_view:UnknownAlongView" in added["against"]
    assert (work / "runs" / "mine" / "run.rrd").stat().st_size > 0
    (snippet,) = _blocks("python")
    (work / "gym_snippet.py").write_text(snippet)
    assert "observed surface voxels:" in _run([python, "gym_snippet.py"], work, env)
