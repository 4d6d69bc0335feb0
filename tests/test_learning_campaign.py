"""The training campaign (``l2s learn``): rounds, ledger, resume, the evaluation split, mirror and ranking."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from l2s_mj.cli import main
from l2s_mj.errors import L2SError
from l2s_mj.learning.campaign import CampaignConfig, Ledger, development_plan, episode_plan, parse_budget
from l2s_mj.learning.cities import EVALUATION_SCENES
from l2s_mj.learning.ranking import (
    MIRROR_AXIS,
    listwise_loss,
    mirror_inputs,
    pairwise_loss,
    step_groups,
    within_step_metrics,
)
from l2s_mj.mapping import Grid, MultiScaleConfig, VoxelMap, multiscale_input

TINY = """
[campaign]
seed = 3
init = "learned.pt"
[cities]
styles = ["washington2"]
fixed = ["default"]
size = 60.0
episodes_per_layout = 1
[datagen]
steps = 3
width = 48
height = 32
episodes_per_round = 2
on_policy_episodes = 1
policy_every = 2
[train]
batch_size = 16
loss = "l2+pairwise"
[development]
styles = ["paris"]
steps = 3
every_rounds = 2
"""


def write_campaign(folder: Path, text: str = TINY) -> Path:
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


def digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.pt"))}


def learn(campaign: Path, state: Path, work: Path, rounds: int) -> int:
    """One slice, as a user runs it: its own ``l2s learn`` process."""
    command = [sys.executable, "-m", "l2s_mj", "learn", str(campaign), "--rounds", str(rounds), "--state", str(state),
               "--work", str(work), "--threads", "1", "--quiet"]
    return subprocess.run(command, capture_output=True, text=True, timeout=900).returncode


def test_a_resumed_campaign_equals_an_uninterrupted_one(tmp_path):
    campaign = write_campaign(tmp_path)
    work = tmp_path / "work"
    assert learn(campaign, tmp_path / "whole", work, 3) == 0
    assert learn(campaign, tmp_path / "sliced", work, 1) == 0
    assert learn(campaign, tmp_path / "sliced", work, 2) == 0
    whole, sliced = digests(tmp_path / "whole"), digests(tmp_path / "sliced")
    assert set(whole) == {"model.pt", "optimiser.pt", "best.pt", "policy.pt"} and whole == sliced
    ledger_whole = json.loads((tmp_path / "whole" / "ledger.json").read_text())
    ledger_sliced = json.loads((tmp_path / "sliced" / "ledger.json").read_text())
    strip = [{k: v for k, v in row.items() if k != "slice"} for row in ledger_whole["rounds"]]
    assert strip == [{k: v for k, v in row.items() if k != "slice"} for row in ledger_sliced["rounds"]]
    assert len(ledger_sliced["slices"]) == 2 and ledger_sliced["slices"][1]["first_round"] == 1
    seeds = [e["seed"] for row in ledger_sliced["rounds"] for e in row["episodes"]]
    assert len(seeds) == 6 and len(set(seeds)) == 6
    assert [e["on_policy"] for e in ledger_sliced["rounds"][0]["episodes"]] == [True, False]
    lines = (tmp_path / "sliced" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 3 and "development" in json.loads(lines[1])
    assert "Rounds: 3" in (tmp_path / "sliced" / "README.md").read_text()
    exported = tmp_path / "shipped" / "campaign.pt"
    exported.parent.mkdir()
    export = ["learn", str(campaign), "--state", str(tmp_path / "sliced"), "--export", str(exported)]
    assert main(export) == 0
    assert exported.read_bytes() == (tmp_path / "sliced" / "best.pt").read_bytes()
    readme = (tmp_path / "shipped" / "campaign.README.md").read_text()
    best = ledger_sliced["best"]
    assert f"highest {best['metric']}" in readme and f"round {best['round']}" in readme
    assert "Rounds: 3, fresh samples consumed" in readme and "| 1 |" in readme and "--replay" in readme
    users = tmp_path / "shipped" / "users.pt"
    users.write_bytes(b"a user's file")
    assert main(export[:-1] + [str(users)]) == 2 and users.read_bytes() == b"a user's file"
    assert main(export) == 0  # its own earlier output is replaced


def test_the_state_is_refused_when_it_does_not_match_its_ledger(tmp_path):
    campaign = write_campaign(tmp_path)
    state = tmp_path / "state"
    assert learn(campaign, state, tmp_path / "work", 1) == 0
    before = digests(state) | {"ledger.json": hashlib.sha256((state / "ledger.json").read_bytes()).hexdigest()}
    model = state / "model.pt"
    original = model.read_bytes()
    model.write_bytes(original[:-10] + b"0123456789")
    with pytest.raises(L2SError, match="model.pt does not match the ledger"):
        from l2s_mj.learning.campaign import run_slice

        run_slice(campaign, state=state, work=tmp_path / "work", max_rounds=1, progress=False)
    model.write_bytes(original)
    ledger_bytes = (state / "ledger.json").read_bytes()
    (state / "ledger.json").write_text(json.dumps(json.loads(ledger_bytes) | {"campaign_version": 0}))
    assert learn(campaign, state, tmp_path / "work", 1) == 2
    (state / "ledger.json").write_bytes(ledger_bytes)
    write_campaign(tmp_path, TINY.replace("seed = 3", "seed = 4"))
    assert learn(campaign, state, tmp_path / "work", 1) == 2
    after = digests(state) | {"ledger.json": hashlib.sha256((state / "ledger.json").read_bytes()).hexdigest()}
    assert after == before


@pytest.mark.parametrize("change, message", [
    ('fixed = ["default"]', f'fixed = ["{EVALUATION_SCENES[0]}"]'),
    ("[train]", "[train]\nbogus = 1"),
    ("[train]", "[trian]\n[train]"),
    ('loss = "l2+pairwise"', 'loss = "hinge"'),
    ("episodes_per_round = 2", "episodes_per_round = 0"),
    ('init = "learned.pt"', 'init = "no_such_checkpoint.pt"'),
])
def test_bad_campaign_files_are_one_line(tmp_path, capsys, change, message):
    campaign = write_campaign(tmp_path, TINY.replace(change, message))
    assert main(["learn", str(campaign), "--rounds", "1", "--state", str(tmp_path / "state"), "--quiet"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("l2s learn: error: campaign") and "\n" not in error
    assert not (tmp_path / "state").exists()


def test_an_evaluation_scene_is_refused_as_a_training_city():
    with pytest.raises(L2SError, match="evaluation scene"):
        CampaignConfig(cities=CampaignConfig().cities.__class__(fixed=("osm_munich",)))


def test_the_plan_never_hands_out_a_seed_twice_and_keeps_development_apart():
    config = CampaignConfig()
    plans = [episode_plan(config, e) for e in range(2000)]
    assert len({p["seed"] for p in plans}) == 2000
    assert [p["round"] for p in plans[:9]] == [0, 0, 0, 0, 1, 1, 1, 1, 2]
    names = {p["city"]["name"] for p in plans}
    assert not names & set(EVALUATION_SCENES)
    new = [p["city"] for p in plans if "style" in p["city"]]
    assert len({c["seed"] for c in new}) == len({c["name"] for c in new}) > 100
    development = development_plan(config)
    assert not {p["city"]["name"] for p in development} & names
    assert not {p["seed"] for p in development} & {p["seed"] for p in plans}
    assert episode_plan(config, 17) == episode_plan(CampaignConfig(), 17)


def test_budget_parsing():
    assert parse_budget("2h") == 7200 and parse_budget("90m") == 5400 and parse_budget("600") == 600
    with pytest.raises(L2SError, match="budget"):
        parse_budget("soon")
    with pytest.raises(L2SError, match="budget"):
        parse_budget("-1h")


def test_ledger_counts():
    ledger = Ledger({"rounds": [{"episodes": [{"samples": 5, "seed": 1}, {"samples": 7, "seed": 2}]}]})
    assert ledger.rounds == 1 and ledger.samples() == 12 and ledger.seeds() == [1, 2]


def test_mirror_reflects_the_input_of_a_mirrored_world_exactly():
    """A map mirrored across the camera's vertical plane gives the H-reflected input; labels are kept."""
    grid = Grid((0.0, 0.0, 0.0), (64, 64, 32), 0.25)
    rng = np.random.default_rng(0)
    original = VoxelMap(grid)
    original.logodds[...] = rng.normal(0, 2, grid.shape).astype(np.float32)
    original.obs_count[...] = rng.integers(0, 5, grid.shape).astype(np.uint16)
    original.refresh()
    mirrored = VoxelMap(grid)
    mirrored.logodds[...] = original.logodds[:, ::-1, :]
    mirrored.obs_count[...] = original.obs_count[:, ::-1, :]
    mirrored.refresh()
    pose = [[9.0, 8.0, 4.0, 0.0, 0.0, 0.0]]  # y = 8 m: the grid's middle plane, the camera looking along +x
    x = multiscale_input(original, pose, MultiScaleConfig()).numpy()
    y = multiscale_input(mirrored, pose, MultiScaleConfig()).numpy()
    assert np.array_equal(mirror_inputs(x, np.array([True])), y)
    assert not np.array_equal(x, y)
    both = np.concatenate([x, y])
    flipped = mirror_inputs(both, np.array([False, True]))
    assert np.array_equal(flipped[0], x[0]) and np.array_equal(flipped[1], np.flip(y[0], axis=MIRROR_AXIS))


def test_within_step_metrics_match_hand_computed_values():
    groups = np.array([0, 0, 0, 1, 1, 1, 2, 2])
    target = np.array([1.0, 2.0, 3.0, 4.0, 0.0, 2.0, 5.0, 5.0])
    prediction = np.array([0.1, 0.2, 0.3, 0.0, 1.0, 0.5, 1.0, 2.0])
    metrics = within_step_metrics(prediction, target, groups)
    assert metrics["within_step_spearman"] == pytest.approx((1.0 - 1.0) / 2)  # group 2 has equal targets
    assert metrics["ranked_steps"] == 2
    assert metrics["top1_regret"] == pytest.approx((0.0 + 1.0 + 0.0) / 3)
    assert metrics["regret_steps"] == 3
    assert list(step_groups(np.array(["a", "a", "b"]), np.array([1, 1, 1]), np.array([0, 0, 0]))) == [0, 0, 1]


def test_pairwise_loss_orders_within_a_step_only():
    prediction = torch.tensor([2.0, 0.0, 0.0, 5.0])
    target = torch.tensor([1.0, 0.0, 1.0, 0.0])
    groups = torch.tensor([0, 0, 1, 1])
    softplus = torch.nn.functional.softplus
    expected = (softplus(torch.tensor(-2.0)) + softplus(torch.tensor(5.0))) / 2
    assert float(pairwise_loss(prediction, target, groups)) == pytest.approx(float(expected))
    assert float(pairwise_loss(prediction, torch.zeros(4), groups)) == 0.0


def test_listwise_loss_is_the_cross_entropy_of_each_steps_softmax():
    prediction = torch.tensor([2.0, 0.0, 1.0, 1.5, 7.0], requires_grad=True)
    target = torch.tensor([1.0, 0.0, 0.0, 2.0, 5.0])
    groups = torch.tensor([4, 4, 9, 9, 1])  # group 1 has one sample: no ranking, left out
    expected = sum(-(torch.softmax(target[s], 0) * torch.log_softmax(prediction[s].detach(), 0)).sum()
                   for s in (slice(0, 2), slice(2, 4))) / 2
    loss = listwise_loss(prediction, target, groups)
    assert float(loss.detach()) == pytest.approx(float(expected))
    loss.backward()
    assert prediction.grad[4] == 0 and prediction.grad[2] > 0 > prediction.grad[3]
    assert float(listwise_loss(prediction.detach(), target, torch.arange(5))) == 0.0


def test_a_new_phase_is_recorded_and_its_replay_equals_the_state(tmp_path):
    from l2s_mj.learning.campaign import replay, run_slice

    campaign, state, work = write_campaign(tmp_path), tmp_path / "state", tmp_path / "work"
    run_slice(campaign, state=state, work=work, max_rounds=2, progress=False)
    second = TINY.replace('loss = "l2+pairwise"', 'loss = "l2+pairwise"\nema = 0.5\nlr = 5e-5') \
        + '[selection]\nmetric = "mean_spearman"\n'
    write_campaign(tmp_path, second)
    before = digests(state)
    with pytest.raises(L2SError, match="--new-phase"):
        run_slice(campaign, state=state, work=work, max_rounds=1, progress=False)
    write_campaign(tmp_path, second.replace("seed = 3", "seed = 4"))
    with pytest.raises(L2SError, match="campaign.seed 4 differs"):
        run_slice(campaign, state=state, work=work, max_rounds=1, progress=False, new_phase=True)
    assert digests(state) == before
    write_campaign(tmp_path, second)
    run_slice(campaign, state=state, work=work, max_rounds=2, progress=False, new_phase=True)
    ledger = json.loads((state / "ledger.json").read_text())
    assert [phase["first_round"] for phase in ledger["phases"]] == [0, 2] and len(ledger["rounds"]) == 4
    assert ledger["config"]["train"]["ema"] == 0.5 and ledger["phases"][0]["config"]["train"]["ema"] == 0.0
    assert ledger["best"]["phase"] == 1 and ledger["best"]["metric"] == "mean_spearman"
    assert digests(state)["average.pt"] != digests(state)["model.pt"]
    readme = (state / "README.md").read_text()
    assert "train.ema 0.0 -> 0.5" in readme and "train.lr 0.0001 -> 5e-05" in readme and "--replay" in readme
    with pytest.raises(L2SError, match="same as|those of"):
        run_slice(campaign, state=state, work=work, max_rounds=1, progress=False, new_phase=True)

    replayed = tmp_path / "replayed"
    replay(campaign, state / "ledger.json", replayed, work=work, progress=False)
    again = json.loads((replayed / "ledger.json").read_text())
    assert digests(replayed) == digests(state)
    assert [r["episodes"] for r in again["rounds"]] == [r["episodes"] for r in ledger["rounds"]]
    assert again["phases"] == ledger["phases"] and again["best"] == ledger["best"]
    with pytest.raises(L2SError, match="not empty"):
        replay(campaign, state / "ledger.json", replayed, work=work, progress=False)
    assert main(["learn", str(campaign), "--replay", str(campaign), "--state", str(tmp_path / "r2"), "--quiet"]) == 2
    assert main(["learn", str(campaign), "--replay", str(state / "ledger.json"), "--quiet"]) == 2
    assert not (tmp_path / "r2").exists()


def test_selection_values_are_larger_for_better():
    from l2s_mj.learning.campaign import selection_value

    pooled = {"all": {"spearman": 0.8, "within_step_spearman": 0.6, "top1_regret": 0.2}}
    assert selection_value(pooled, "mean_spearman") == pytest.approx(0.7)
    assert selection_value(pooled, "top1_regret") == -0.2
    assert selection_value({"all": {**pooled["all"], "spearman": None}}, "mean_spearman") == -float("inf")
