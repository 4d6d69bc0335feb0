"""eval/campaign_ablation.py: arms that differ by one setting, their shared data, every row, paired intervals."""

import hashlib
import json
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from eval_scripts import EVAL, load_eval_script
from test_learning_campaign import write_campaign

from l2s_mj.learning.campaign import development_cache, episode_plan

ARMS = ("base", "no_mirror")


def ablation(tmp: Path, *extra: str) -> subprocess.CompletedProcess:
    """The script, as a user runs it, on the tiny campaign: one round, one small held-out scene."""
    command = [sys.executable, str(EVAL / "campaign_ablation.py"), "--campaign", str(write_campaign(tmp)),
               "--rounds", "1", "--out", str(tmp / "out"), "--heldout-out", str(tmp / "heldout"),
               "--heldout-scenes", "paris", "--episodes", "1", "--steps", "3", "--width", "48", "--height", "32",
               "--quiet", *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ablation")
    finished = ablation(tmp, "--arms", *ARMS, "--json", str(tmp / "ablation.json"))
    assert finished.returncode == 0, finished.stderr
    return tmp, json.loads((tmp / "ablation.json").read_text())


def test_arms_differing_by_one_setting_train_on_the_same_data(run):
    tmp, result = run
    files = {arm: tomllib.loads((tmp / "out" / arm / "campaign.toml").read_text()) for arm in ARMS}
    keys = {(section, key) for table in files.values() for section in table for key in table[section]}
    changed = {(section, key) for section, key in keys
               if files["base"][section].get(key) != files["no_mirror"][section].get(key)}
    assert changed == {("train", "mirror")}
    base, other = result["arms"]["base"], result["arms"]["no_mirror"]
    assert base["plan"] == other["plan"] and len(base["plan"]) == 2
    assert (base["samples"], base["batches"]) == (other["samples"], other["batches"]) and base["samples"] > 0
    caches = [next((tmp / "out" / arm / "work").glob("development-*.npz")) for arm in ARMS]
    assert len({hashlib.sha256(path.read_bytes()).hexdigest() for path in caches}) == 1
    assert all(result["arms"][arm][key] > 0 for arm in ARMS for key in ("trainer_cpu_s", "datagen_cpu_s"))


def test_the_json_has_every_row_compared_with_the_base_arm(run):
    _, result = run
    assert set(result["sets"]) == {"development", "paris"}
    for data in result["sets"].values():
        assert set(data["rows"]) == {"init", *ARMS} and data["episodes"] >= 1
        for name, row in data["rows"].items():
            assert row["samples"] > 0 and row["steps"] > 0 and -1.0 <= row["spearman"] <= 1.0
            assert ("minus_base" in row) == (name != "base")
        for name in ("init", "no_mirror"):
            cell = data["rows"][name]["minus_base"]["within_step_spearman"]
            assert cell["ci95"][0] <= cell["difference"] <= cell["ci95"][1]
    assert result["conclusion"].startswith("Development layouts, within_step_spearman")


def test_a_finished_run_is_read_back_and_bad_input_is_one_line(run):
    tmp, result = run
    again = ablation(tmp, "--arms", *ARMS)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["sets"] == result["sets"]
    (tmp / "bad").mkdir()
    refused = ablation(tmp / "bad", "--rounds", "0")
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1 and "--rounds" in refused.stderr
    assert not (tmp / "bad" / "out").exists()


def test_a_scorer_against_itself_has_an_interval_of_zero_width_at_zero():
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(40), 6)
    target = rng.random(len(groups))
    prediction = target + rng.normal(0, 0.3, len(groups))
    rows = load_eval_script("campaign_ablation").paired_rows(
        target, groups, {"base": prediction, "same": prediction.copy(), "other": rng.random(len(groups))}, "base")
    for metric, cell in rows["same"]["minus_base"].items():
        assert cell == {"difference": 0.0, "ci95": [0.0, 0.0]}, metric
    other = rows["other"]["minus_base"]["spearman"]
    assert other["ci95"][0] < other["difference"] < other["ci95"][1] < 0
    assert rows["base"]["steps"] == 40 and rows["base"]["ranked_steps"] == 40


def test_the_arms_plans_and_the_shared_development_set(tmp_path):
    module = load_eval_script("campaign_ablation")
    files = module.arm_files(write_campaign(tmp_path), ["base", "fixed_cities", "off_policy"], tmp_path / "out")
    configs = {arm: config for arm, (_, config) in files.items()}
    plans = {arm: [episode_plan(config, e) for e in range(8)] for arm, config in configs.items()}
    assert {p["city"]["name"] for p in plans["fixed_cities"]} == set(configs["base"].cities.fixed)
    assert any("style" in p["city"] for p in plans["base"])
    assert [p["on_policy"] for p in plans["off_policy"]] == [False] * 8
    assert [p["seed"] for p in plans["off_policy"]] == [p["seed"] for p in plans["base"]]
    caches = {development_cache(config, tmp_path).name for config in configs.values()}
    assert len(caches) == 1
    steps = replace(configs["base"], development=replace(configs["base"].development, steps=4))
    assert development_cache(steps, tmp_path).name not in caches


def test_more_rounds_continue_each_arm_from_its_state(run):
    tmp, result = run
    longer = ablation(tmp, "--arms", "base", "--rounds", "2")
    assert longer.returncode == 0, longer.stderr
    base = json.loads(longer.stdout)["arms"]["base"]
    assert (base["rounds"], base["slices"]) == (2, 2) and base["plan"][:2] == result["arms"]["base"]["plan"]
    assert base["trainer_cpu_s"] > result["arms"]["base"]["trainer_cpu_s"]
    shorter = ablation(tmp, "--arms", "base", "--rounds", "1")
    assert shorter.returncode == 2 and "holds 2 rounds" in shorter.stderr
