"""Data efficiency of the learning campaign at equal compute: one ingredient of the campaign file off per arm.

    python eval/campaign_ablation.py [--campaign campaigns/scorenet.toml] [--rounds 6] [--threads 1] \
        [--arms base no_mirror l2_loss listwise_loss off_policy fixed_cities terrain_style] [--out build/campaign_ablation] \
        [--heldout-out build/campaign_eval --episodes 2 --steps 100 --width 320 --height 240] \
        [--json eval/results/campaign_ablation.json]

Each arm is the campaign file with the few settings of ``ARMS`` changed (and ``COMMON``'s, for every
arm), run by ``learning.campaign.run_slice`` in a process of its own for ``--rounds`` rounds from the
file's init checkpoint, with its own state and work folders under ``--out/ARM/``. Arms with the
same rounds train the same number of rounds of about the same number of samples (mirror
augmentation reflects half of them in place, it adds none); each arm's trainer and datagen CPU
seconds are recorded so that the reader can check the compute was equal. A finished arm is read back;
``--rounds`` above an earlier run's continues each arm from its state. Every arm reads one development
set (generated once into ``--out/development``; an arm that would change it is refused) and the
held-out sets of ``eval/campaign_eval.py`` (seed 100: washington2 and every evaluation scene).

Each arm's final checkpoint and the init checkpoint are evaluated on the development layouts and
on every held-out scene: global Spearman's rho, within-step Spearman and top-1 regret (what the
planner feels, ``learning.ranking``). Every row is compared with the base arm by a paired 95 %
percentile bootstrap over step groups (the same resampled steps for every checkpoint, so the pairs
are exact; steps of one episode are correlated and each arm is one training run, so the intervals
understate the spread over episodes and seeds). Prints one JSON object. Its conclusion reads the development rows only (the selection
metric of the campaign file); the evaluation-city rows are reported, never used to choose.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
import tomllib
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from l2s_mj.geometry import CameraSpec
from l2s_mj.io import atomic_write_json
from l2s_mj.learning.cities import HELDOUT_SEED, TRAINING_STYLES, heldout_sets

BASE = "base"
ARMS = {
    BASE: {},
    "no_mirror": {"train": {"mirror": False}},
    "l2_loss": {"train": {"loss": "l2"}},
    "listwise_loss": {"train": {"loss": "l2+listwise"}},
    "off_policy": {"datagen": {"on_policy_episodes": 0}},
    "fixed_cities": {"cities": {"styles": []}},
    "terrain_style": {"cities": {"styles": [*TRAINING_STYLES, "terrain_medium"]}},  # sloped ground, not surface
}
# Every arm: no development evaluation inside the run (the arms are compared on their final checkpoint here).
COMMON = {"development": {"every_rounds": 1_000_000}}
INIT = "init"
METRICS = ("spearman", "within_step_spearman", "top1_regret")
SECTIONS = ("campaign", "cities", "datagen", "train", "development", "selection")


def arm_settings(base: dict, arm: str) -> dict:
    """The campaign file's tables with ``COMMON``'s and the arm's overrides."""
    settings = {name: dict(table) for name, table in base.items()}
    for overrides in (COMMON, ARMS[arm]):
        for section, values in overrides.items():
            settings.setdefault(section, {}).update(values)
    return settings


def toml_text(settings: dict) -> str:
    """A campaign file of ``settings`` (tables of strings, numbers, booleans and lists: JSON's forms are TOML's)."""
    lines = []
    for section in (name for name in SECTIONS if name in settings):
        lines += [f"[{section}]", *(f"{key} = {json.dumps(value)}" for key, value in settings[section].items()), ""]
    return "\n".join(lines)


def arm_files(campaign: Path, arms: list[str], out: Path) -> dict[str, tuple[str, object]]:
    """Each arm's campaign file text and config, all validated before anything is written."""
    from l2s_mj.learning.campaign import CampaignConfig

    base = tomllib.loads(campaign.read_text())
    init = base.get("campaign", {}).get("init")
    if init and (campaign.parent / init).is_file():
        base["campaign"]["init"] = os.path.relpath(campaign.parent / init, out / BASE)
    files = {}
    with tempfile.TemporaryDirectory() as scratch:
        for arm in arms:
            text = toml_text(arm_settings(base, arm))
            path = Path(scratch) / f"{arm}.toml"
            path.write_text(text)
            files[arm] = (text, CampaignConfig.from_toml(path))
    return files


def shared_development(configs: dict, out: Path, workers: int, progress: bool) -> list:
    """The development set, generated once into ``out/development`` and placed in every arm's work folder."""
    from l2s_mj.errors import L2SError
    from l2s_mj.learning.campaign import development_cache, development_set

    shared = out / "development"
    development = development_set(configs[BASE], shared, workers, progress=progress)
    source = development_cache(configs[BASE], shared)
    for arm, config in configs.items():
        target = development_cache(config, out / arm / "work")
        if target.name != source.name:
            raise L2SError(f"campaign_ablation: arm {arm!r} changes the development set; an arm may not override "
                           "the seed, the development layouts or steps, cities.size or the camera")
        if not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)
    return development


def train_arm(config_path: str, state: str, work: str, rounds: int, threads: int, workers: int) -> dict:
    """Worker: run one arm's rounds; its trainer's CPU seconds and those of its datagen processes."""
    from l2s_mj.learning.campaign import run_slice

    trainer_started = time.process_time()
    children_started = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    result = run_slice(config_path, state=state, work=work, budget=30 * 86400.0, max_rounds=rounds,
                       workers=workers, threads=threads, progress=False)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"rounds": result.rounds, "samples": result.samples, "wall_s": round(time.perf_counter() - started, 1),
            "trainer_cpu_s": round(time.process_time() - trainer_started, 1),
            "datagen_cpu_s": round(children.ru_utime + children.ru_stime
                                   - children_started.ru_utime - children_started.ru_stime, 1)}


def run_arm(arm: str, text: str, out: Path, args) -> dict:
    """Train one arm in a process of its own (or read what an earlier run of this command left)."""
    from l2s_mj.errors import L2SError
    from l2s_mj.executor import Executor

    folder = out / arm
    config_path, state, compute_path = folder / "campaign.toml", folder / "state", folder / "compute.json"
    earlier = None
    if compute_path.is_file() and config_path.is_file() and config_path.read_text() == text:
        earlier = json.loads(compute_path.read_text())
        if earlier["rounds"] == args.rounds:
            return earlier
        if earlier["rounds"] > args.rounds:
            raise L2SError(f"campaign_ablation: {state} holds {earlier['rounds']} rounds, more than --rounds "
                           f"{args.rounds}; give --rounds {earlier['rounds']} or another --out")
    elif state.exists() and any(state.iterdir()):
        raise L2SError(f"campaign_ablation: {state} holds an arm's state of another or unfinished run; "
                       "remove it or give another --out")
    folder.mkdir(parents=True, exist_ok=True)
    config_path.write_text(text)
    with Executor(train_arm, 1, label=f"campaign_ablation: {arm}", always_pool=True) as runner:
        runner.submit(str(config_path), str(state), str(folder / "work"),
                      args.rounds - (earlier["rounds"] if earlier else 0), args.threads, args.workers)
        compute = runner.next_result()
    if earlier:  # a run of fewer rounds continued (run_slice resumes its state exactly): the compute adds up
        compute |= {key: round(earlier[key] + compute[key], 1) for key in ("wall_s", "trainer_cpu_s", "datagen_cpu_s")}
    compute_path.write_text(json.dumps(compute, indent=1) + "\n")
    return compute


def arm_summary(state: Path) -> dict:
    """What an arm consumed, from its ledger: samples, batches, episodes, slices (processes that ran its
    rounds), on-policy episodes, cities and the plan of its episodes (city, seed, on-policy)."""
    ledger = json.loads((state / "ledger.json").read_text())
    episodes = [episode for row in ledger["rounds"] for episode in row["episodes"]]
    return {"samples": sum(e["samples"] for e in episodes),
            "batches": sum(row["losses"]["batches"] for row in ledger["rounds"]),
            "episodes": len(episodes), "slices": len(ledger["slices"]), "on_policy_episodes": sum(e["on_policy"] for e in episodes),
            "cities": sorted({e["city"]["name"] for e in episodes}),
            "plan": [[e["city"]["name"], e["seed"], e["on_policy"]] for e in episodes]}


def heldout_predictions(checkpoints: dict, folders: dict, autocast_dtype) -> dict:
    """Per held-out scene: oracle scores, step groups and every checkpoint's scores."""
    from l2s_mj.learning.dataset import ShardedDataset, ShardSubset
    from l2s_mj.learning.evaluate import predict
    from l2s_mj.learning.train import layout_from_map_config
    from l2s_mj.scorenet import check_input_layout, load_checkpoint

    models = {name: load_checkpoint(path) for name, path in checkpoints.items()}
    sets = {}
    for scene, folder in folders.items():
        dataset = ShardedDataset([folder])
        subset = ShardSubset(dataset, range(len(dataset.shards)))
        sets[scene] = {"predictions": {}, "episodes": len({shard.episode for shard in dataset.shards})}
        for name, (model, meta) in models.items():
            check_input_layout(meta, layout_from_map_config(dataset.map_config))
            prediction, target, groups = predict(model, meta, subset, autocast_dtype=autocast_dtype)
            sets[scene] |= {"target": target, "groups": groups}
            sets[scene]["predictions"][name] = prediction
    return sets


def development_predictions(checkpoints: dict, development: list, autocast: bool) -> dict:
    """The development set's oracle scores, step groups and every checkpoint's scores."""
    import numpy as np

    from l2s_mj.learning.campaign import predict_scores
    from l2s_mj.learning.ranking import step_groups
    from l2s_mj.scorenet import load_checkpoint

    inputs = np.concatenate([s.inputs for s in development])
    scene = np.concatenate([np.full(len(s), s.scene) for s in development])
    episode = np.concatenate([np.full(len(s), s.episode) for s in development])
    predictions = {}
    for name, path in checkpoints.items():
        model, meta = load_checkpoint(path)
        predictions[name] = predict_scores(model, meta, inputs, autocast=autocast)
    return {"target": np.concatenate([s.targets for s in development]).astype(np.float64),
            "groups": step_groups(scene, episode, np.concatenate([s.step for s in development])),
            "predictions": predictions, "episodes": len(development)}


def paired_rows(target, groups, predictions: dict, reference: str) -> dict:
    """Each scorer's metrics, and its difference from ``reference`` with a paired 95 % percentile
    bootstrap interval over step groups (the same resampled groups for every scorer)."""
    import numpy as np
    from scipy.stats import rankdata

    from l2s_mj.benchmark.statistics import CONFIDENCE, RESAMPLES, SEED
    from l2s_mj.learning.ranking import step_values, within_step_metrics

    order = np.argsort(groups, kind="stable")
    members = np.split(order, np.flatnonzero(np.diff(groups[order])) + 1)
    draws = np.random.default_rng(SEED).integers(0, len(members), (RESAMPLES, len(members)))
    per_step = {name: dict(zip(METRICS[1:], step_values(p, target, groups))) for name, p in predictions.items()}

    def centred_ranks(values):
        ranks = rankdata(values)
        return ranks - ranks.mean()

    def spearman(prediction, target_ranks, index):
        ranks = centred_ranks(prediction[index])
        with np.errstate(invalid="ignore", divide="ignore"):
            return float(ranks @ target_ranks / np.sqrt((ranks @ ranks) * (target_ranks @ target_ranks)))

    resampled_rho = {name: np.empty(RESAMPLES) for name in predictions}
    for k, draw in enumerate(draws):
        index = np.concatenate([members[g] for g in draw])
        target_ranks = centred_ranks(target[index])
        for name, prediction in predictions.items():
            resampled_rho[name][k] = spearman(prediction, target_ranks, index)
    whole = np.arange(len(target))
    full_rho = {name: spearman(p, centred_ranks(target), whole) for name, p in predictions.items()}
    tail = 100 * (1.0 - CONFIDENCE) / 2.0
    rows = {}
    for name, prediction in predictions.items():
        row = {"spearman": full_rho[name], **within_step_metrics(prediction, target, groups),
               "samples": int(len(target)), "steps": len(members)}
        if name != reference:
            differences = {"spearman": (full_rho[name] - full_rho[reference],
                                        resampled_rho[name] - resampled_rho[reference])}
            for metric in METRICS[1:]:
                step_difference = per_step[name][metric] - per_step[reference][metric]
                defined = ~np.isnan(step_difference)
                totals = np.where(defined, step_difference, 0.0)[draws].sum(axis=1)
                with np.errstate(invalid="ignore", divide="ignore"):
                    differences[metric] = (float(np.mean(step_difference[defined])) if defined.any() else None,
                                           totals / defined[draws].sum(axis=1))
            row[f"minus_{reference}"] = {
                metric: {"difference": point,
                         "ci95": [float(np.nanpercentile(values, tail)), float(np.nanpercentile(values, 100 - tail))]
                         if point is not None else None}
                for metric, (point, values) in differences.items()}
        rows[name] = row
    return rows


def conclusion(development_rows: dict, metric: str, arms: list[str]) -> str:
    """Which ingredients the development layouts support, by the campaign file's selection metric alone."""
    better = -1.0 if metric == "top1_regret" else 1.0
    parts = []
    for arm in arms:
        if arm == BASE:
            continue
        cell = development_rows[arm][f"minus_{BASE}"][metric]
        low, high = cell["ci95"]
        verdict = "not resolved" if low <= 0 <= high else \
            ("better than base" if better * cell["difference"] > 0 else "worse than base")
        parts.append(f"{arm} {cell['difference']:+.3f} [{low:+.3f}, {high:+.3f}] ({verdict})")
    return (f"Development layouts, {metric} of each arm minus base's: " + "; ".join(parts)
            + ". Chosen on the development layouts only; the evaluation-city rows are reported, not used to choose.")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", default="campaigns/scorenet.toml", help="the base campaign file")
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    parser.add_argument("--rounds", type=int, default=6, help="rounds each arm trains")
    parser.add_argument("--threads", type=int, default=1, help="trainer and evaluation threads")
    parser.add_argument("--workers", type=int, default=1, help="datagen worker processes")
    parser.add_argument("--out", default="build/campaign_ablation", help="the arms' state and work folders")
    parser.add_argument("--heldout-out", default="build/campaign_eval", help="the held-out sets (campaign_eval's)")
    parser.add_argument("--heldout-scenes", nargs="+", default=None, help="default: campaign_eval's scenes")
    parser.add_argument("--episodes", type=int, default=2, help="held-out episodes per scene")
    parser.add_argument("--steps", type=int, default=100, help="held-out episode steps")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--inference-dtype", default="auto")
    parser.add_argument("--json", default=None, help="also write the JSON here")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)

    import torch

    from l2s_mj.errors import L2SError, check_int
    from l2s_mj.learning.campaign import machine, resolve_init
    from l2s_mj.utilities.learned import BFLOAT16, resolve_inference_dtype

    started = time.perf_counter()
    arms = [BASE, *(arm for arm in dict.fromkeys(args.arms) if arm != BASE)]
    out = Path(args.out)
    try:
        check_int(args.rounds, "campaign_ablation: --rounds", 1, 10_000)
        check_int(args.threads, "campaign_ablation: --threads", 1, 1024)
        campaign = Path(args.campaign)
        if not campaign.is_file():
            raise L2SError(f"campaign_ablation: --campaign {campaign}: no such file")
        files = arm_files(campaign, arms, out)
        configs = {arm: config for arm, (_, config) in files.items()}
        if not configs[BASE].init:
            raise L2SError(f"campaign_ablation: {campaign} has no campaign.init; the arms start from one checkpoint")
        dtype = resolve_inference_dtype(args.inference_dtype)
        torch.set_num_threads(args.threads)
        development = shared_development(configs, out, args.workers, not args.quiet)
        folders = heldout_sets(Path(args.heldout_out), args.episodes, args.steps, CameraSpec(args.width, args.height),
                               args.workers, scenes=args.heldout_scenes)
        compute = {}
        for arm in arms:
            if not args.quiet:
                print(f"campaign_ablation: arm {arm} ({args.rounds} rounds)", file=sys.stderr)
            compute[arm] = run_arm(arm, files[arm][0], out, args)
        checkpoints = {INIT: resolve_init(configs[BASE].init, campaign),
                       **{arm: out / arm / "state" / "model.pt" for arm in arms}}
        if not args.quiet:
            print("campaign_ablation: evaluating", file=sys.stderr)
        sets = {"development": development_predictions(checkpoints, development, dtype == BFLOAT16),
                **heldout_predictions(checkpoints, folders, torch.bfloat16 if dtype == BFLOAT16 else None)}
    except L2SError as error:
        print(f"campaign_ablation: error: {error}", file=sys.stderr)
        return 2
    rows = {name: {"episodes": data["episodes"],
                   "rows": paired_rows(data["target"], data["groups"], data["predictions"], BASE)}
            for name, data in sets.items()}
    summaries = {arm: {"overrides": ARMS[arm], **compute[arm], **arm_summary(out / arm / "state")} for arm in arms}
    output = {"benchmark": "campaign_ablation",
              "command": "python eval/campaign_ablation.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "machine": machine(), "campaign": str(campaign), "common_overrides": COMMON, "rounds": args.rounds,
              "threads": args.threads, "inference_dtype": dtype, "init": configs[BASE].init,
              "heldout": {"seed": HELDOUT_SEED, "episodes_per_scene": args.episodes,
                          "steps": args.steps, "camera": [args.width, args.height]},
              "arms": summaries, "sets": rows,
              "conclusion": conclusion(rows["development"]["rows"], configs[BASE].selection.metric, arms),
              "seconds": round(time.perf_counter() - started, 1)}
    print(atomic_write_json(args.json, output) if args.json else json.dumps(output, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
