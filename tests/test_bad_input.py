"""Hostile and careless input to every command: one line on stderr, exit code 2, nothing of the user's lost.

Each CLI case runs in a folder tree of the user's own files (a thesis, a data file, someone's HDF5
shard); after the command the tree must be byte for byte and mode for mode what it was.
"""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from l2s_mj.cli import main
from l2s_mj.errors import L2SError
from l2s_mj.io import LOCK_FILE, output_dir
from l2s_mj.utilities.learned import DEFAULT_CHECKPOINT

TINY_BENCH = {"name": "tiny", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 1,
              "rerun": False, "episode": {"steps": 2, "camera": {"width": 32, "height": 24}}}
TINY_EPISODE = ["--scene", "default", "--steps", "1", "--width", "32", "--height", "24"]
EXPLORE = ["explore", "--utility", "frontier", "--no-mesh", *TINY_EPISODE]
DATAGEN = ["datagen", "--samples", "5", "--episodes", "1", "--workers", "1", "--quiet", *TINY_EPISODE]


def toml_value(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key} = {toml_value(item)}" for key, item in value.items()) + "}"
    return json.dumps(value)


def toml_text(values: dict) -> str:
    return "".join(f"{key} = {toml_value(value)}\n" for key, value in values.items())


def dead_pid() -> int:
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None, p.stat().st_mode)
            for p in sorted(root.rglob("*"))}


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A huge-network and a NaN-normalisation checkpoint, otherwise valid copies of the shipped one."""
    folder = tmp_path_factory.mktemp("checkpoints")
    payload = torch.load(DEFAULT_CHECKPOINT, weights_only=True)
    huge = dict(payload, meta=dict(payload["meta"], net=dict(payload["meta"]["net"], hidden=[1e8, 1e8])))
    torch.save(huge, folder / "huge.pt")
    torch.save(dict(payload, meta=dict(payload["meta"], target_std=math.nan)), folder / "nan.pt")
    return folder


@pytest.fixture
def home(tmp_path, monkeypatch):
    """The user's files, with the working directory inside them."""
    root = tmp_path / "home"
    (root / "user" / "sub").mkdir(parents=True)
    (root / "user" / "thesis.txt").write_text("four years of work")
    (root / "user" / "sub" / "data.csv").write_text("1,2,3\n")
    (root / "data" / "shards").mkdir(parents=True)
    (root / "data" / "shards" / "mine.h5").write_bytes(b"someone's shard")
    (root / "work").mkdir()
    (root / "empty").mkdir()
    (root / "work" / "draft.txt").write_text("draft")
    configs = root / "configs"
    configs.mkdir()
    episode = TINY_BENCH["episode"]
    bad_values = {"word_episodes": {"episodes": "two"}, "number_scenes": {"scenes": 5}, "slash_name": {"name": "../up"}}
    bad_episodes = {"negative_seed": {"seed": -3}, "fractional_steps": {"steps": 2.5}, "huge_steps": {"steps": 10**9},
                    "bool_width": {"camera": {"width": True, "height": 24}}, "steps6": {"steps": 6},
                    "half_dtype": {"inference_dtype": "half"}, "number_dtype": {"inference_dtype": 16},
                    "unknown_setting": {"stpes": 3}}
    values = {"tiny": {}, **bad_values, **{name: {"episode": {**episode, **bad}} for name, bad in bad_episodes.items()}}
    for name, changes in values.items():
        (configs / f"{name}.toml").write_text(toml_text(dict(TINY_BENCH, **changes)))
    (configs / "binary.toml").write_bytes(bytes(range(256)) * 8)
    (root / "user.rrd").mkdir()
    monkeypatch.chdir(root / "work")
    return root


def run_cli(argv, capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err


CASES = [
    ("explore into the user's folder", [*EXPLORE, "--out", "{home}/user"], "not empty and not the output of an earlier l2s explore"),
    ("explore --out .", [*EXPLORE, "--out", "."], "not empty"),
    ("explore --out ..", [*EXPLORE, "--out", ".."], "not empty"),
    ("explore --out /proc/x", [*EXPLORE, "--out", "/proc/x"], "cannot create"),
    ("explore --out under a file", [*EXPLORE, "--out", "{home}/user/thesis.txt/run"], "is a file"),
    ("explore --out name too long", [*EXPLORE, "--out", "x" * 300], "File name too long"),
    ("explore absurd steps", ["explore", "--scene", "default", "--utility", "frontier", "--steps", "99999999999999999999"],
     "steps must be between 0 and 100000"),
    ("explore negative seed", [*EXPLORE, "--seed", "-3", "--out", "{home}/new"], "seed must be between 0"),
    ("explore unknown planner", [*EXPLORE, "--planner", "nope", "--out", "{home}/new"], "planner: unknown name 'nope'"),
    ("explore unknown motion mode", [*EXPLORE, "--motion", "fly", "--out", "{home}/new"], "motion mode 'fly': unknown"),
    ("explore negative travel lambda", [*EXPLORE, "--travel-lambda", "-1", "--out", "{home}/new"],
     "travel_lambda must be >= 0"),
    ("explore lookahead depth 0", [*EXPLORE, "--planner", "lookahead", "--lookahead-depth", "0", "--out", "{home}/new"],
     "lookahead_depth must be >= 1"),
    ("explore lookahead budget too small", [*EXPLORE, "--planner", "lookahead", "--lookahead-budget", "9",
                                            "--out", "{home}/new"], "cannot be met by depth 2 with beam 3"),
    ("datagen unknown motion mode", [*DATAGEN, "--motion", "fly", "--out", "{home}/new"], "motion mode 'fly': unknown"),
    ("explore fractional steps", ["explore", "--scene", "default", "--utility", "frontier", "--steps", "2.5"],
     "invalid int value: '2.5'"),
    ("explore learned, missing checkpoint", [*EXPLORE, "--utility", "learned", "--checkpoint", "{home}/none.pt",
                                             "--out", "{home}/new/run"], "none.pt not found"),
    ("explore into an empty folder, failing", [*EXPLORE, "--utility", "learned", "--checkpoint", "{home}/none.pt",
                                               "--out", "{home}/empty"], "none.pt not found"),
    ("explore unknown utility", ["explore", "--scene", "default", "--utility", "nope", "--out", "{home}/new"], "unknown name 'nope'"),
    ("explore huge image", [*EXPLORE, "--width", "100000", "--out", "{home}/new"], "width must be between 1 and 4096"),
    ("explore NaN field of view", [*EXPLORE, "--hfov", "nan", "--out", "{home}/new"], "FOV"),
    ("datagen negative seed", [*DATAGEN, "--seed", "-3", "--out", "{home}/new"], "--seed must be between 0"),
    ("datagen into the user's folder", [*DATAGEN, "--out", "{home}/user"], "not the output of an earlier l2s datagen"),
    ("datagen --out /proc/x", [*DATAGEN, "--out", "/proc/x"], "cannot create"),
    ("datagen --out under a file", [*DATAGEN, "--out", "{home}/user/thesis.txt/data"], "is a file"),
    ("datagen --out .", [*DATAGEN, "--out", "."], "not empty"),
    ("datagen zero samples", [*DATAGEN, "--samples", "0", "--out", "{home}/new"], "--samples must be between 1"),
    ("datagen zero workers", [*DATAGEN, "--workers", "0", "--out", "{home}/new"], "--workers must be >= 1"),
    ("bench negative seed", ["bench", "--config", "{home}/configs/negative_seed.toml", "--out", "{home}/new"],
     "seed must be between 0"),
    ("bench episodes as a word", ["bench", "--config", "{home}/configs/word_episodes.toml"], "episodes must be an integer"),
    ("bench scenes as a number", ["bench", "--config", "{home}/configs/number_scenes.toml"], "scenes must be a list"),
    ("bench fractional steps", ["bench", "--config", "{home}/configs/fractional_steps.toml"], "steps must be an integer, got 2.5"),
    ("bench absurd steps", ["bench", "--config", "{home}/configs/huge_steps.toml"], "episode: steps must be between 0 and 100000"),
    ("bench boolean width", ["bench", "--config", "{home}/configs/bool_width.toml"], "width must be an integer"),
    ("bench name with a slash", ["bench", "--config", "{home}/configs/slash_name.toml"], "name must be letters"),
    ("bench negative steps override", ["bench", "--config", "{home}/configs/tiny.toml", "--steps", "-1"], "steps must be between 0"),
    ("bench into the user's folder", ["bench", "--config", "{home}/configs/tiny.toml", "--out", "{home}/user"],
     "not the output of an earlier l2s bench"),
    ("bench unknown inference dtype", ["bench", "--config", "{home}/configs/half_dtype.toml"],
     "episode: inference dtype 'half': unknown (choose from auto, float32, bfloat16)"),
    ("bench unknown episode setting", ["bench", "--config", "{home}/configs/unknown_setting.toml"],
     "episode: unknown setting 'stpes'"),
    ("bench inference dtype as a number", ["bench", "--config", "{home}/configs/number_dtype.toml"],
     "inference dtype 16: unknown"),
    ("bench unknown inference dtype override", ["bench", "--config", "{home}/configs/tiny.toml", "--inference-dtype",
                                                "fp16"], "inference dtype 'fp16': unknown"),
    ("explore unknown inference dtype", [*EXPLORE, "--inference-dtype", "int8", "--out", "{home}/new"],
     "episode: inference dtype 'int8': unknown"),
    ("datagen unknown inference dtype", [*DATAGEN, "--inference-dtype", "int8", "--out", "{home}/new"],
     "datagen: --inference-dtype: inference dtype 'int8': unknown"),
    ("eval-model unknown inference dtype", ["eval-model", str(DEFAULT_CHECKPOINT), "--data", "{home}/data",
                                            "--inference-dtype", "half"], "inference dtype 'half': unknown"),
    ("bench zero workers", ["bench", "--config", "{home}/configs/tiny.toml", "--workers", "0"], "--workers must be >= 1"),
    ("eval-model unwritable --json", ["eval-model", str(DEFAULT_CHECKPOINT), "--data", "{home}/data",
                                      "--json", "/proc/x/rows.json"], "--json /proc/x/rows.json"),
    ("eval-model --json is a folder", ["eval-model", str(DEFAULT_CHECKPOINT), "--data", "{home}/data",
                                       "--json", "{home}/user"], "is a folder"),
    ("eval-model absurd network", ["eval-model", "{checkpoints}/huge.pt", "--data", "{home}/data"], "more than the limit"),
    ("eval-model NaN normalisation", ["eval-model", "{checkpoints}/nan.pt", "--data", "{home}/data"],
     "target normalisation must be finite"),
    ("train unwritable --out", ["train", "--data", "{home}/data", "--out", "/proc/x/model.pt"], "--out /proc/x/model.pt"),
    ("train NaN learning rate", ["train", "--data", "{home}/data", "--out", "{home}/new.pt", "--lr", "nan"], "--lr must be"),
    ("train zero batch", ["train", "--data", "{home}/data", "--out", "{home}/new.pt", "--batch-size", "0"],
     "--batch-size must be between 1"),
    ("sensor check negative seed", ["sensor", "check", "--seed", "-1"], "--seed must be between 0"),
    ("sensor check zero poses", ["sensor", "check", "--poses", "0"], "--poses must be between 1"),
    ("sensor check short pose", ["sensor", "check", "--pose", "1", "2"], "--pose takes X Y Z"),
    ("sensor check NaN pose", ["sensor", "check", "--pose", "1", "2", "nan"], "--pose value must be a finite number"),
    ("sensor check huge resolution", ["sensor", "check", "--resolution", "99999x10"], "--resolution width"),
    ("explore learned on a missing GPU", [*EXPLORE, "--utility", "learned", "--device", "cuda:7", "--out", "{home}/new"],
     "device 'cuda:7'"),
    ("train on a missing GPU", ["train", "--data", "{home}/data", "--out", "{home}/new.pt", "--device", "cuda:7"],
     "--device 'cuda:7'"),
    ("scenes build negative seed", ["scenes", "build", "default", "--seed", "-1", "--out", "{home}/new"],
     "--seed must be between 0"),
    ("scenes build huge size", ["scenes", "build", "default", "--size", "1e9", "--out", "{home}/new"],
     "exceeds the voxel budget"),
    ("scenes build negative hull time limit", ["scenes", "build", "default", "--hull-time-limit", "-1", "--out",
                                                "{home}/new"], "--hull-time-limit must be > 0"),
    ("scenes build zero voxel size", ["scenes", "build", "default", "--voxel-size", "0", "--out", "{home}/new"],
     "--voxel-size must be > 0"),
    ("compare empty utility name", ["compare", "--scene", "default", "--utilities", "frontier,,random"],
     "an empty name in 'frontier,,random'"),
    ("compare --out a folder", ["compare", "--scene", "default", "--utilities", "frontier,random", "--out",
                                "{home}/user.rrd"], "is a folder"),
    ("starts make impossible min surface", ["starts", "make", "--scene", "default", "--min-surface", "100000000",
                                            "--out", "{home}/new.json"], "a --min-surface between 1 and"),
    ("starts make --out a folder", ["starts", "make", "--scene", "default", "--out", "{home}/user", "--force"],
     "name the manifest file"),
    ("bench --ray where nothing listens", ["bench", "--config", "{home}/configs/tiny.toml", "--out", "{home}/new",
                                          "--ray", "127.0.0.1:9"], "nothing answers at the Ray address"),
    ("datagen-cities given a bench config", ["datagen-cities", "--config", "{home}/configs/tiny.toml", "--out",
                                             "{home}/new"], "no [cities] table"),
    ("bench binary config", ["bench", "--config", "{home}/configs/binary.toml"], "not a text file"),
]


@pytest.mark.parametrize("argv, message", [case[1:] for case in CASES], ids=[case[0] for case in CASES])
def test_bad_input_is_one_line_exit_2_and_touches_nothing(argv, message, home, checkpoints, tmp_path, capsys):
    argv = [arg.format(home=home, checkpoints=checkpoints) for arg in argv]
    before = snapshot(tmp_path)
    code, stderr = run_cli(argv, capsys)
    assert code == 2, stderr
    assert "Traceback" not in stderr
    assert len(stderr.strip().splitlines()) == 1, stderr
    assert message in stderr
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("argv", [["bench", "--config", "{home}/configs/tiny.toml"], [*EXPLORE, "--out", "{home}/new"],
                                  [*DATAGEN, "--out", "{home}/new"],
                                  ["eval-model", str(DEFAULT_CHECKPOINT), "--data", "{home}/data"]],
                         ids=["bench", "explore", "datagen", "eval-model"])
def test_bfloat16_on_a_cpu_without_it_is_one_line_exit_2(argv, home, monkeypatch, capsys):
    from l2s_mj.utilities import learned

    monkeypatch.setattr(learned, "cpu_supports_bfloat16", lambda: False)
    before = snapshot(home)
    code, stderr = run_cli([arg.format(home=home) for arg in argv] + ["--inference-dtype", "bfloat16"], capsys)
    assert code == 2 and len(stderr.strip().splitlines()) == 1, stderr
    assert "inference dtype bfloat16: this CPU has no native bfloat16" in stderr
    assert snapshot(home) == before


def test_forced_explore_keeps_the_users_files_and_reruns_replace_only_its_own(home, capsys):
    user = home / "user"
    before = snapshot(user)
    assert main([*EXPLORE, "--out", str(user), "--force"]) == 0
    after = snapshot(user)
    assert {name: after[name] for name in before} == before
    assert (user / "trace.json").is_file() and (user / "run.rrd").is_file()
    run = home / "run"
    assert main([*EXPLORE, "--out", str(run)]) == 0
    (run / "notes.txt").write_text("mine")
    stale = run / f".run.rrd.{dead_pid()}.tmp"
    stale.write_bytes(b"partial log of a killed run")
    first = (run / "trace.json").read_text()
    assert main([*EXPLORE, "--out", str(run)]) == 0
    assert (run / "notes.txt").read_text() == "mine" and not stale.exists()
    assert json.loads((run / "trace.json").read_text())["obs_surf"] == json.loads(first)["obs_surf"]
    capsys.readouterr()


def test_datagen_never_deletes_a_shard_it_did_not_write(home, capsys):
    before = snapshot(home / "data")
    code, stderr = run_cli([*DATAGEN, "--out", str(home / "data"), "--force"], capsys)
    assert code == 2 and "shards/ was not made by l2s datagen" in stderr
    assert snapshot(home / "data") == before
    data = home / "fresh"
    assert main([*DATAGEN, "--out", str(data)]) == 0
    manifest = json.loads((data / "manifest.json").read_text())
    assert [shard["file"] for shard in manifest["shards"]] == ["default-000000.h5"]
    (data / "shards" / "default-000001.h5").write_bytes(b"a look-alike of the user's")
    code, stderr = run_cli([*DATAGEN, "--episodes", "2", "--samples", "100000", "--out", str(data)], capsys)
    assert code == 2 and "default-000001.h5 exists but was not written by this dataset" in stderr
    assert len(stderr.strip().splitlines()) == 1
    assert (data / "shards" / "default-000001.h5").read_bytes() == b"a look-alike of the user's"


@pytest.mark.parametrize("command", ["bench", "datagen", "explore"])
def test_a_locked_output_folder_is_refused_and_a_stale_lock_taken_over(command, home, capsys):
    argv = {"bench": ["bench", "--config", str(home / "configs" / "tiny.toml")], "datagen": DATAGEN,
            "explore": EXPLORE}[command]
    out = home / "busy"
    with output_dir(out, command):
        before = snapshot(out)
        code, stderr = run_cli([*argv, "--out", str(out)], capsys)
        assert code == 2 and f"in use by another l2s {command} (pid {os.getpid()})" in stderr, stderr
        assert snapshot(out) == before
    (out / LOCK_FILE).write_text(json.dumps({"pid": dead_pid(), "command": command}))
    with output_dir(out, command) as claim:
        assert json.loads((out / LOCK_FILE).read_text())["pid"] == os.getpid() and claim.path == out
    assert not (out / LOCK_FILE).exists()


def test_bench_folder_of_other_settings_is_refused_naming_them(home, capsys):
    out = home / "results"
    code, stderr = run_cli(["bench", "--config", str(home / "configs" / "tiny.toml"), "--out", str(out),
                            "--workers", "1", "--quiet"], capsys)
    assert code == 0, stderr
    before = snapshot(out)
    code, stderr = run_cli(["bench", "--config", str(home / "configs" / "steps6.toml"), "--out", str(out)], capsys)
    assert code == 2 and "holds results of other settings (steps 2 -> 6)" in stderr, stderr
    assert snapshot(out) == before


def test_tasks_load_and_actions_validate_their_arguments():
    import tasks

    small = dict(utility="frontier", steps=2, camera=None, rerun_mesh=False)
    from l2s_mj.geometry import CameraSpec

    small["camera"] = CameraSpec(32, 24)
    for bad, message in [({"seed": -1}, "seed must be between 0"), ({"steps": 10**8}, "steps must be between"),
                         ({"steps": 20_000}, "GiB of observations"), ({"utility": "nope"}, "unknown name"),
                         ({"steps": 2.0}, "steps must be an integer"), ({"max_candidates": 0}, "max_candidates"),
                         ({"bogus": 1}, "unknown argument 'bogus'")]:
        with pytest.raises(L2SError, match=message) as error:
            tasks.load("default", **dict(small, **bad))
        assert "\n" not in str(error.value)
    env = tasks.load("default", **small)
    try:
        env.reset()
        for action in (0.7, "0", True, np.bool_(True), math.nan, [0, 1], None, np.array([0, 1]), np.float32(0)):
            with pytest.raises(L2SError, match="action must be an integer"):
                env.step(action)
        assert env.step(np.array(0, dtype=np.int32)).reward >= 0
    finally:
        env.close()


def _children(pid: int) -> list:
    import psutil

    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def test_killed_bench_leaves_no_orphan_workers(home):
    import psutil

    command = [sys.executable, "-m", "l2s_mj", "bench", "--config", str(home / "configs" / "tiny.toml"),
               "--out", str(home / "results"), "--workers", "2", "--quiet"]
    parent = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1])))
    deadline = time.time() + 120
    workers = []
    while time.time() < deadline and parent.poll() is None and len(workers) < 2:
        workers = [p for p in _children(parent.pid) if "spawn_main" in " ".join(p.cmdline())]
        time.sleep(0.1)
    assert len(workers) == 2
    everything = _children(parent.pid)
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    gone, alive = psutil.wait_procs(everything, timeout=20)
    assert not alive, [p.cmdline() for p in alive]


def test_sigterm_leaves_no_temporary_files(home):
    out = home / "long"
    command = [sys.executable, "-m", "l2s_mj", "explore", "--scene", "default", "--utility", "frontier",
               "--steps", "100000", "--width", "32", "--height", "24", "--no-mesh", "--out", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1])))
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.glob(".run.rrd.*.tmp")):
        time.sleep(0.05)
    assert list(out.glob(".run.rrd.*.tmp"))
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 128 + signal.SIGTERM
    assert "l2s explore: terminated\n" in stderr
    assert "Traceback" not in stderr
    assert not out.exists(), sorted(p.name for p in out.iterdir())
