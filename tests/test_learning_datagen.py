"""Datagen on the tiny ``default`` scene: process pool == local Ray, resume after kill -9, training."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from l2s_mj.geometry import CameraSpec
from l2s_mj.learning.datagen import DatagenConfig, run_datagen
from l2s_mj.learning.dataset import DatasetManifest, ShardedDataset, read_shard

CAMERA = CameraSpec(160, 120, 90.0)
STEPS = 2


def tiny_config(episodes):
    return DatagenConfig(scene="default", samples=10**6, steps=STEPS, seed=7, camera=CAMERA, max_episodes=episodes)


def shard_arrays(root):
    manifest = DatasetManifest.load(root)
    return {entry["episode"]: read_shard(root / "shards" / name) for name, entry in manifest.shards.items()}


def assert_same_samples(a, b):
    assert sorted(a) == sorted(b)
    for episode in a:
        for key in a[episode]:
            np.testing.assert_array_equal(a[episode][key], b[episode][key], err_msg=f"episode {episode} {key}")


@pytest.fixture(scope="module")
def pool_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("pool") / "data"
    result = run_datagen(tiny_config(2), out, workers=2, progress=False)
    assert result.episodes == 2 and result.samples > 0
    return out


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}})
    yield ray
    ray.shutdown()


def test_samples_are_complete_and_labelled(pool_dataset):
    dataset = ShardedDataset(pool_dataset)
    manifest = DatasetManifest.load(pool_dataset)
    assert manifest.input_shape == [6, 8, 16, 16]
    assert manifest.map_config["input_layout"]["grid"] == [8, 16, 16]
    for arrays in shard_arrays(pool_dataset).values():
        count = len(arrays["targets"])
        assert arrays["inputs"].shape == (count, 6, 8, 16, 16) and arrays["inputs"].dtype == np.float16
        assert set(arrays["step"].tolist()) <= set(range(STEPS + 1))
        assert np.all(arrays["targets"] >= 0) and np.any(arrays["targets"] > 0)
        assert np.all(np.diff(arrays["obs_surf"][np.r_[True, np.diff(arrays["step"]) != 0]]) >= 0)
        occupancy, uncertainty = arrays["inputs"][:, 0], arrays["inputs"][:, 1]
        assert occupancy.min() >= 0 and occupancy.max() <= 1 and uncertainty.min() >= 0 and uncertainty.max() <= 1
    assert len(dataset) == manifest.samples


def test_local_ray_gives_the_same_samples(pool_dataset, local_ray, tmp_path):
    out = tmp_path / "ray"
    result = run_datagen(tiny_config(2), out, ray_address="local", progress=False)
    assert result.episodes == 2
    assert_same_samples(shard_arrays(pool_dataset), shard_arrays(out))


def test_resume_after_kill_loses_and_duplicates_nothing(pool_dataset, tmp_path):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "l2s_mj", "datagen", "--scene", "default", "--samples", "1000000",
               "--out", str(out), "--workers", "1", "--seed", "7", "--steps", str(STEPS), "--episodes", "3",
               "--width", "160", "--height", "120", "--quiet"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None:
        if (out / "manifest.json").is_file() and json.loads((out / "manifest.json").read_text())["episodes"] >= 1:
            break
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    assert process.wait() == -signal.SIGKILL
    done_before = DatasetManifest.load(out).finished_episodes("default")
    assert 1 <= len(done_before) < 3
    finished = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    report = json.loads(finished.stdout.strip().splitlines()[-1])
    assert report["episodes"] == 3 and report["samples_per_second_per_core"] > 0
    manifest = DatasetManifest.load(out)
    assert manifest.finished_episodes("default") == {0, 1, 2}
    assert not list((out / "shards").glob(".*"))
    arrays = shard_arrays(out)
    assert manifest.samples == sum(len(a["targets"]) for a in arrays.values())
    reference = shard_arrays(pool_dataset)
    assert_same_samples(reference, {e: arrays[e] for e in reference})


def test_training_on_generated_samples_lowers_the_loss(pool_dataset, tmp_path):
    import torch

    from l2s_mj.learning.evaluate import evaluate_checkpoint
    from l2s_mj.learning.train import TrainConfig, train

    torch.set_num_threads(1)
    config = TrainConfig(lr=1e-3, batch_size=8, max_epochs=4, patience=100)
    result = train([pool_dataset], tmp_path / "model.pt", config, progress=False)
    assert result.history[-1]["train_mse"] < result.history[0]["train_mse"]
    rows = evaluate_checkpoint(tmp_path / "model.pt", [pool_dataset])["rows"]
    assert [row["name"] for row in rows] == ["default train", "default test"]
    assert sum(row["samples"] for row in rows) == DatasetManifest.load(pool_dataset).samples


def test_learned_policy_datagen_records_its_checkpoint(tmp_path):
    from l2s_mj.errors import L2SError
    from l2s_mj.utilities.learned import DEFAULT_CHECKPOINT

    config = DatagenConfig(scene="default", samples=10**6, steps=STEPS, seed=7, camera=CAMERA, max_episodes=1,
                           policy="learned", checkpoint=str(DEFAULT_CHECKPOINT))
    result = run_datagen(config, tmp_path / "data", workers=1, progress=False)
    assert result.samples > 0
    generator = DatasetManifest.load(tmp_path / "data").generator
    assert generator["utility"] == "learned" and len(generator["checkpoint_sha256"]) == 64
    with pytest.raises(L2SError, match="needs --checkpoint"):
        DatagenConfig(scene="default", samples=1, policy="learned")
    with pytest.raises(L2SError, match="unknown --policy"):
        DatagenConfig(scene="default", samples=1, policy="random")
    with pytest.raises(L2SError):
        run_datagen(tiny_config(1), tmp_path / "data", workers=1, progress=False)


def test_same_seed_same_bytes_and_a_damaged_shard_comes_back(pool_dataset, tmp_path):
    from l2s_mj.errors import L2SError
    from l2s_mj.learning.datagen import datagen_command

    out = tmp_path / "again"
    run_datagen(tiny_config(2), out, workers=1, progress=False)
    pool, again = DatasetManifest.load(pool_dataset), DatasetManifest.load(out)
    assert {n: s["sha256"] for n, s in pool.shards.items()} == {n: s["sha256"] for n, s in again.shards.items()}
    for name in pool.shards:
        assert (out / "shards" / name).read_bytes() == (pool_dataset / "shards" / name).read_bytes()
    shard = out / "shards" / sorted(again.shards)[1]
    shard.write_bytes(shard.read_bytes()[:-100])
    with pytest.raises(L2SError, match="truncated"):
        ShardedDataset(out)
    run_datagen(tiny_config(2), out, workers=1, progress=False)
    assert shard.read_bytes() == (pool_dataset / "shards" / shard.name).read_bytes()
    command = datagen_command(DatasetManifest.load(pool_dataset)).split()
    assert command[:2] == ["l2s", "datagen"] and command[command.index("--seed") + 1] == "7"
    command[command.index("--out") + 1] = str(tmp_path / "recorded")
    finished = subprocess.run([sys.executable, "-m", "l2s_mj", *command[1:], "--workers", "1", "--quiet"],
                              capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    recorded = DatasetManifest.load(tmp_path / "recorded")
    assert {n: s["sha256"] for n, s in recorded.shards.items()} == {n: s["sha256"] for n, s in pool.shards.items()}
