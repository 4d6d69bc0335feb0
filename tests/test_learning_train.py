"""Sharded dataset storage, the split by episode, training and evaluation on synthetic samples."""

import json
import os
import warnings

import numpy as np
import pytest
import torch

from l2s_mj.errors import L2SError
from l2s_mj.learning.dataset import DatasetManifest, EpisodeSamples, ShardedDataset, write_shard
from l2s_mj.learning.evaluate import evaluate_checkpoint, markdown_table
from l2s_mj.learning.train import TrainConfig, train
from l2s_mj.scorenet import CheckpointMeta, NetConfig, ScoreNet, make_input_layout, save_checkpoint

GRID = (4, 8, 8)
SMALL_NET = NetConfig(grid=GRID, blocks=1, units=2, features=4, hidden=(32, 16), dropout=0.1)
MAP_CONFIG = {"voxel_size": 0.4, "input_layout": make_input_layout(3, GRID, 0.4)}


def synthetic_episode(scene, episode, count=48, seed=0):
    rng = np.random.default_rng(seed * 1000 + episode)
    inputs = rng.random((count, 6, *GRID)).astype(np.float16)
    targets = inputs[:, 1, :, 2:6, 2:6].astype(np.float32).mean(axis=(1, 2, 3)) * 10.0
    return EpisodeSamples(
        scene=scene,
        episode=episode,
        inputs=inputs,
        targets=targets.astype(np.float32),
        step=np.repeat(np.arange(count // 8), 8).astype(np.int32)[:count],
        pose=rng.normal(size=(count, 6)).astype(np.float32),
        obs_surf=np.linspace(0, 5, count).astype(np.float32),
    )


def make_dataset(root, scene="train_city", episodes=6, count=48, map_config=MAP_CONFIG):
    manifest = DatasetManifest.open_or_create(root, map_config)
    for episode in range(episodes):
        manifest.add(write_shard(root, synthetic_episode(scene, episode, count)), input_shape=(6, *GRID))
    return manifest


def test_shards_manifest_and_split_by_episode(tmp_path):
    manifest = make_dataset(tmp_path / "data", episodes=10)
    assert manifest.samples == 480 and manifest.bytes_per_sample() > 0
    dataset = ShardedDataset(tmp_path / "data")
    train_set, val_set = dataset.split(0.2, seed=3)
    assert len(val_set.indices) == 2 and len(train_set.indices) == 8
    assert not train_set.episodes() & val_set.episodes()
    seen = {"train": set(), "val": set()}
    for name, subset in (("train", train_set), ("val", val_set)):
        count = 0
        for batch in subset.batches(batch_size=32, shuffle=True, seed=1, buffer_samples=100):
            assert batch["inputs"].dtype == np.float32 and batch["inputs"].shape[1:] == (6, *GRID)
            seen[name] |= set(batch["episode"].tolist())
            count += len(batch["targets"])
        assert count == len(subset)
    assert not seen["train"] & seen["val"]
    assert seen["val"] == {e for _, e in val_set.episodes()}
    ordered = np.concatenate([b["targets"] for b in dataset.all().batches(64, shuffle=False)])
    np.testing.assert_array_equal(ordered, dataset.all().targets())


def test_bad_dataset_folders(tmp_path):
    with pytest.raises(L2SError, match="empty"):
        (tmp_path / "empty").mkdir()
        ShardedDataset(tmp_path / "empty")
    make_dataset(tmp_path / "a", episodes=3)
    other = {"voxel_size": 0.2, "input_layout": make_input_layout(3, GRID, 0.2)}
    make_dataset(tmp_path / "b", episodes=2, map_config=other)
    with pytest.raises(L2SError, match="map configuration differs"):
        ShardedDataset([tmp_path / "a", tmp_path / "b"])
    with pytest.raises(L2SError, match="map configuration differs"):
        DatasetManifest.open_or_create(tmp_path / "a", other)
    shard = tmp_path / "a" / "shards" / "train_city-000001.h5"
    whole = shard.read_bytes()
    shard.write_bytes(whole[:200])
    with pytest.raises(L2SError, match="shard train_city-000001.h5 is 200 bytes .*truncated"):
        ShardedDataset(tmp_path / "a")
    shard.write_bytes(whole[:-1] + bytes([whole[-1] ^ 1]))
    with pytest.raises(L2SError, match="changed after it was written"):
        ShardedDataset(tmp_path / "a")
    shard.unlink()
    with pytest.raises(L2SError, match="train_city-000001.h5 is missing"):
        ShardedDataset(tmp_path / "a")
    reopened = DatasetManifest.open_or_create(tmp_path / "a", MAP_CONFIG)
    assert reopened.finished_episodes("train_city") == {0, 2}
    assert {s.episode for s in ShardedDataset(tmp_path / "a").shards} == {0, 2}


def test_resumed_training_equals_an_uninterrupted_run(tmp_path):
    torch.set_num_threads(1)
    make_dataset(tmp_path / "data", episodes=5, count=40)
    config = TrainConfig(lr=3e-3, batch_size=16, max_epochs=3, patience=10, buffer_samples=60, net=SMALL_NET)
    whole = train([tmp_path / "data"], tmp_path / "whole" / "model.pt", config, progress=False)
    train([tmp_path / "data"], tmp_path / "parts" / "model.pt", TrainConfig(**{**config.__dict__, "max_epochs": 1}),
          progress=False)
    parts = train([tmp_path / "data"], tmp_path / "parts" / "model.pt", config, progress=False)
    drop = ("seconds",)
    assert [{k: v for k, v in row.items() if k not in drop} for row in parts.history] == \
        [{k: v for k, v in row.items() if k not in drop} for row in whole.history]
    for name in ("model.pt", "model.last.pt"):
        a = torch.load(tmp_path / "whole" / name, weights_only=False)
        b = torch.load(tmp_path / "parts" / name, weights_only=False)
        weights = "model" if name == "model.last.pt" else "state_dict"
        assert a[weights].keys() == b[weights].keys()
        for key in a[weights]:
            assert torch.equal(a[weights][key], b[weights][key]), (name, key)
    assert torch.equal(torch.load(tmp_path / "whole" / "model.last.pt", weights_only=False)["torch_rng"],
                       torch.load(tmp_path / "parts" / "model.last.pt", weights_only=False)["torch_rng"])
    readme = (tmp_path / "parts" / "model.README.md").read_text()
    data, out = (os.path.relpath(path) for path in (tmp_path / "data", tmp_path / "parts" / "model.pt"))
    assert f"l2s train --data {data} --out {out} --epochs 3" in readme  # relative: no machine's path in a README
    assert f" {tmp_path}" not in readme
    assert "Epochs run: 3" in readme and "no generator recorded" in readme


def test_training_lowers_loss_resumes_and_evaluates(tmp_path):
    torch.set_num_threads(1)
    make_dataset(tmp_path / "train", episodes=6, count=64)
    make_dataset(tmp_path / "other", scene="other_city", episodes=2, count=64)
    config = TrainConfig(lr=3e-3, batch_size=32, max_epochs=3, patience=10, net=SMALL_NET)
    out = tmp_path / "ckpt" / "model.pt"
    first = train([tmp_path / "train"], out, config, progress=False)
    assert first.epochs == 3 and out.is_file()
    assert (tmp_path / "ckpt" / "model.loss.png").stat().st_size > 0
    resumed = train([tmp_path / "train"], out, TrainConfig(**{**config.__dict__, "max_epochs": 6}), progress=False)
    history = resumed.history
    assert [row["epoch"] for row in history] == list(range(6))
    lines = (tmp_path / "ckpt" / "model.metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["epoch"] for line in lines] == list(range(6))
    assert history[-1]["train_mse"] < history[0]["train_mse"]
    assert min(row["val_loss"] for row in history) < history[0]["val_loss"]
    result = evaluate_checkpoint(out, [tmp_path / "train", tmp_path / "other"])
    names = [row["name"] for row in result["rows"]]
    assert names == ["train_city train", "train_city test", "other_city"]
    assert [row["samples"] for row in result["rows"]] == [320, 64, 128]
    assert "Spearman's rho" in markdown_table(result)


def test_bfloat16_training_lowers_loss_and_is_recorded(tmp_path):
    from l2s_mj.scorenet import load_checkpoint

    torch.set_num_threads(1)
    make_dataset(tmp_path / "train", episodes=6, count=64)
    config = TrainConfig(lr=3e-3, batch_size=32, max_epochs=4, patience=10, bfloat16=True, net=SMALL_NET)
    out = tmp_path / "model.pt"
    history = train([tmp_path / "train"], out, config, progress=False).history
    assert history[-1]["train_mse"] < history[0]["train_mse"]
    _, meta = load_checkpoint(out)
    assert meta.extra["train_config"]["bfloat16"] is True
    assert next(load_checkpoint(out)[0].parameters()).dtype == torch.float32


def test_eval_model_where_prediction_is_target(tmp_path):
    torch.manual_seed(0)
    model = ScoreNet(SMALL_NET).eval()
    meta = CheckpointMeta(net=SMALL_NET, target_mean=2.0, target_std=3.0, input_layout=MAP_CONFIG["input_layout"])
    save_checkpoint(tmp_path / "model.pt", model, meta)
    manifest = DatasetManifest.open_or_create(tmp_path / "data", MAP_CONFIG)
    for episode in range(2):
        samples = synthetic_episode("city", episode)
        with torch.no_grad():
            output = model(torch.from_numpy(samples.inputs.astype(np.float32))).numpy()
        samples.targets = meta.denormalise(output).astype(np.float32)
        manifest.add(write_shard(tmp_path / "data", samples))
    result = evaluate_checkpoint(tmp_path / "model.pt", [tmp_path / "data"])
    (row,) = result["rows"]
    assert row["spearman"] == pytest.approx(1.0, abs=1e-9)
    assert row["mse"] < 1e-8
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ShardedDataset(tmp_path / "data")


def test_open_adopts_renamed_shards_and_drops_partial_ones(tmp_path):
    root = tmp_path / "data"
    manifest = make_dataset(root, episodes=2)
    manifest.begin("train_city-000002.h5")
    write_shard(root, synthetic_episode("train_city", 2))  # killed after the rename, before the manifest
    partial = root / "shards" / ".train_city-000003.h5.abc.tmp"
    partial.write_bytes(b"half a shard")
    manifest.begin("train_city-000004.h5")
    broken = root / "shards" / "train_city-000004.h5"
    broken.write_bytes(b"not hdf5")
    foreign = [root / "shards" / "mine.h5", root / "shards" / "train_city-000005.h5"]
    for path in foreign:
        path.write_bytes(b"the user's")
    manifest = DatasetManifest.open_or_create(root, MAP_CONFIG)
    assert manifest.finished_episodes("train_city") == {0, 1, 2}
    assert not partial.exists() and not broken.exists()
    assert all(path.read_bytes() == b"the user's" for path in foreign)
    with pytest.raises(L2SError, match="not written by this dataset"):
        manifest.begin("train_city-000005.h5")
    assert DatasetManifest.load(root).samples == 3 * 48
    with pytest.raises(L2SError, match="other settings"):
        DatasetManifest.open_or_create(tmp_path / "gen", MAP_CONFIG, {"steps": 5}).save()
        DatasetManifest.open_or_create(tmp_path / "gen", MAP_CONFIG, {"steps": 6})


def test_cli_bad_input_exits_with_2(tmp_path, capsys):
    from l2s_mj.cli import main

    make_dataset(tmp_path / "data", episodes=2)
    truncated = tmp_path / "model.pt"
    save_checkpoint(truncated, ScoreNet(SMALL_NET), CheckpointMeta(net=SMALL_NET))
    truncated.write_bytes(truncated.read_bytes()[:1000])
    assert main(["eval-model", str(truncated), "--data", str(tmp_path / "data")]) == 2
    assert "truncated" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["train", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "m.pt")]) == 2
    assert "empty" in capsys.readouterr().err
    assert main(["datagen", "--scene", "default", "--samples", "0", "--out", str(tmp_path / "d")]) == 2
    capsys.readouterr()
    make_dataset(tmp_path / "one", episodes=1)
    make_dataset(tmp_path / "another", scene="other_city", episodes=1)
    assert main(["train", "--data", str(tmp_path / "one"), str(tmp_path / "another"), "--out",
                 str(tmp_path / "m.pt"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "2 episodes in 2 folders" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "m.pt").exists()
    other = {"voxel_size": 0.2, "input_layout": make_input_layout(3, GRID, 0.2)}
    make_dataset(tmp_path / "other", episodes=2, map_config=other)
    assert main(["train", "--data", str(tmp_path / "data"), str(tmp_path / "other"), "--out", str(tmp_path / "m.pt"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "map configuration differs" in err and len(err.strip().splitlines()) == 1
    shard = tmp_path / "data" / "shards" / "train_city-000000.h5"
    shard.write_bytes(shard.read_bytes()[:-10])
    assert main(["train", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "m.pt"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "truncated" in err and len(err.strip().splitlines()) == 1


def test_each_dataset_folder_keeps_its_own_split(tmp_path):
    make_dataset(tmp_path / "first", episodes=10)
    make_dataset(tmp_path / "second", episodes=5)
    alone_train, alone_val = ShardedDataset(tmp_path / "first").split(0.2, seed=3)
    both = ShardedDataset([tmp_path / "first", tmp_path / "second"])
    train_set, val_set = both.split(0.2, seed=3)
    by_folder = {}
    for shard in val_set.shards:
        by_folder.setdefault(shard.dataset, set()).add(shard.episode)
    assert by_folder[str(tmp_path / "first")] == {e for _, e in alone_val.episodes()}
    assert len(by_folder[str(tmp_path / "second")]) == 1
    assert len(train_set) + len(val_set) == len(both.all())


def test_fine_tuning_starts_from_the_init_checkpoint(tmp_path):
    from l2s_mj.scorenet import load_checkpoint

    torch.set_num_threads(1)
    make_dataset(tmp_path / "first", episodes=6, count=64)
    make_dataset(tmp_path / "second", scene="other_city", episodes=5, count=64)
    config = TrainConfig(lr=3e-3, batch_size=32, max_epochs=3, patience=10, net=SMALL_NET)
    start = tmp_path / "start.pt"
    base = train([tmp_path / "first"], start, config, progress=False)
    _, start_meta = load_checkpoint(start)
    tuned = tmp_path / "tuned.pt"
    frozen = TrainConfig(**{**config.__dict__, "lr": 0.0, "weight_reg": 0.0, "max_epochs": 1,
                            "init_checkpoint": str(start)})
    train([tmp_path / "first", tmp_path / "second"], tuned, frozen, progress=False)
    model, meta = load_checkpoint(tuned)
    start_model, _ = load_checkpoint(start)
    for (name, value), start_value in zip(model.named_parameters(), start_model.parameters()):
        assert torch.equal(value, start_value), name
    assert meta.extra["init_checkpoint"]["manifest_hash"] == start_meta.manifest_hash
    assert (meta.target_mean, meta.target_std) == (start_meta.target_mean, start_meta.target_std)
    assert base.epochs == 3
    first_hash = DatasetManifest.load(tmp_path / "first").content_hash()
    assert meta.extra["validation_episodes"][first_hash] == start_meta.extra["validation_episodes"][first_hash]
    rows = {row["name"]: row for row in evaluate_checkpoint(tuned, [tmp_path / "first"])["rows"]}
    assert rows["train_city test"]["samples"] == 64
    other = TrainConfig(**{**config.__dict__, "init_checkpoint": str(start),
                           "net": NetConfig(grid=GRID, blocks=1, units=1, features=4, hidden=(32, 16))})
    with pytest.raises(L2SError, match="init"):
        train([tmp_path / "first"], tmp_path / "other.pt", other, progress=False)


def test_rho_is_undefined_when_every_oracle_score_is_equal(tmp_path):
    model = ScoreNet(SMALL_NET).eval()
    save_checkpoint(tmp_path / "model.pt", model, CheckpointMeta(net=SMALL_NET, input_layout=MAP_CONFIG["input_layout"]))
    manifest = DatasetManifest.open_or_create(tmp_path / "data", MAP_CONFIG)
    for episode in range(2):
        samples = synthetic_episode("empty_city", episode)
        samples.targets = np.zeros_like(samples.targets)
        manifest.add(write_shard(tmp_path / "data", samples))
    result = evaluate_checkpoint(tmp_path / "model.pt", [tmp_path / "data"])
    (row,) = result["rows"]
    assert row["spearman"] is None and row["constant_targets"] and row["samples"] == 96
    assert "undefined" in markdown_table(result)
    json.dumps(result, allow_nan=False)


def test_a_dataset_is_continued_only_on_the_same_build_of_its_scene(tmp_path):
    identity = {"name": "train_city", "generator": "washington2", "seed": 1, "size": 200.0, "fingerprint": "ab",
                "hull_libraries": {"manifold3d": "3.5.5"}}
    DatasetManifest.open_or_create(tmp_path, MAP_CONFIG, {"scene": "train_city"}, scene=identity)
    DatasetManifest.open_or_create(tmp_path, MAP_CONFIG, {"scene": "train_city"}, scene=dict(identity))
    rebuilt = identity | {"hull_libraries": {"manifold3d": "4.0.0"}}
    with pytest.raises(L2SError, match="another build of its scene in 'hull_libraries'") as error:
        DatasetManifest.open_or_create(tmp_path, MAP_CONFIG, {"scene": "train_city"}, scene=rebuilt)
    assert "\n" not in str(error.value)
