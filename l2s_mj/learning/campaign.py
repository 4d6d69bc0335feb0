"""A training campaign that learns in slices: fresh oracle samples, trained on as they arrive.

A campaign file (TOML, e.g. ``campaigns/scorenet.toml``) fixes everything that decides the
numbers: the training cities, the datagen settings, the optimisation, the development set and the
selection rule, all written before the campaign runs. Work is cut into **rounds**. Round ``r``
generates ``episodes_per_round`` datagen episodes whose cities and seeds are functions of the
campaign seed and the global episode number ``g = r * episodes_per_round + j`` alone, trains on
their samples (``passes`` passes, whole steps per batch) and is then recorded in the **ledger**. A
**slice** (``l2s learn CAMPAIGN --budget 2h``) runs rounds until its wall-clock budget would be
exceeded by one more, datagen in worker processes running a round ahead of the trainer. Its state
is small and meant to be committed: the latest checkpoint ``model.pt``, the optimiser state
``optimiser.pt``, the best development checkpoint ``best.pt``, the current policy ``policy.pt``
(on-policy rounds), ``metrics.jsonl`` and ``ledger.json`` (cities and their generator seeds,
episode seeds, sample counts, policy rounds, code version, CPU and time of every slice).

A round uses only its own samples and reseeds every random choice from (seed, round), so a
campaign resumed from its state on any machine continues exactly where an uninterrupted run would
be, with samples no round has used before; no dataset is kept between slices. A campaign's
settings may change between slices (``--new-phase``; the same seed and init): the ledger keeps
each **phase**'s settings and first round, and the kept ``best.pt`` is rescored on the new phase's
development set and rule. Replaying a lineage (``--replay LEDGER`` into a new state folder) runs
each phase with its own settings for its number of rounds, with as many workers (or a Ray
cluster) as there are. With ``train.ema`` the trainer keeps a moving average of the weights
(``average.pt``); the development set, ``best.pt`` and ``policy.pt`` see the average.

On-policy rounds (DAgger): in policy round ``k`` (rounds ``k P .. k P + P - 1``, ``P =
policy_every``) the first ``on_policy_episodes`` episodes of each round are driven by the
checkpoint at the end of round ``k P - 1`` (the init checkpoint for ``k = 0``), the rest by the
oracle; the labels are always the oracle's. The development scenes are new layouts from a seed
stream of their own, never training cities and never ``EVALUATION_SCENES``; the checkpoint that
is best on them by the file's ``[selection]`` metric is kept as ``best.pt``.
"""

from __future__ import annotations

import copy
import fcntl
import hashlib
import io
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr
from tqdm import tqdm

from l2s_mj.episode import MAX_IMAGE_SIDE, MAX_SEED, MAX_STEPS
from l2s_mj.errors import L2SError, check_float, check_int
from l2s_mj.executor import Executor, cpu_model
from l2s_mj.geometry import CameraSpec
from l2s_mj.io import atomic_write_bytes, atomic_write_text, file_sha256, output_file, read_toml
from l2s_mj.learning.cities import EVALUATION_SCENES, PROCEDURAL_NAMES, STYLES, TRAINING_STYLES, build_city, city_seed
from l2s_mj.learning.datagen import DatagenConfig, episode_seed, generate_episode, map_configuration
from l2s_mj.learning.dataset import EpisodeSamples
from l2s_mj.learning.ranking import listwise_loss, mirror_inputs, pairwise_loss, step_groups, within_step_metrics
from l2s_mj.learning.train import code_version, weight_penalty
from l2s_mj.mapping import DEFAULT_RAY_BIN_DEG, resolve_ray_bin_statistic
from l2s_mj.scenes.build import VOXEL_SIZE
from l2s_mj.scenes.osm import OSM_SCENES
from l2s_mj.scorenet import (
    CheckpointMeta,
    NetConfig,
    ScoreNet,
    check_input_layout,
    load_checkpoint,
    load_tagged,
    save_checkpoint,
)
from l2s_mj.utilities.learned import BFLOAT16, find_checkpoint, resolve_inference_dtype

LEDGER = "ledger.json"
LEDGER_FORMAT = "l2s-campaign-ledger"
CAMPAIGN_VERSION = 1  # bumped when a round's semantics (seeds, sampling, training step) change
MODEL, OPTIMISER, BEST, POLICY, METRICS, README = "model.pt", "optimiser.pt", "best.pt", "policy.pt", \
    "metrics.jsonl", "README.md"
AVERAGE = "average.pt"  # the weights' moving average (train.ema > 0)
OPTIMISER_FORMAT = "l2s-campaign-optimiser"
LOSSES = ("l2", "pairwise", "l2+pairwise", "listwise", "l2+listwise")  # L2, a ranking term, or both
SELECTION_METRICS = ("within_step_spearman", "spearman", "top1_regret", "mean_spearman")  # mean: of the first two
PRECISIONS = ("auto", "float32", "bfloat16")
DEV_SALT = 0x444556  # the development layouts' seed stream, apart from the training layouts'
DEV_EPISODE_BASE = 900_000  # development episode numbers, apart from any training episode's


@dataclass(frozen=True)
class CitiesSection:
    """Training cities: new layouts of each style (a new one every ``episodes_per_layout`` of its
    episodes) interleaved with fixed catalogue / OSM training scenes."""

    styles: tuple = TRAINING_STYLES
    fixed: tuple = ("washington2", "sanfrancisco", "osm_paris")
    size: float = 200.0
    episodes_per_layout: int = 2


@dataclass(frozen=True)
class DatagenSection:
    steps: int = 100
    width: int = 320
    height: int = 240
    hfov: float = CameraSpec.hfov_deg
    episodes_per_round: int = 4
    on_policy_episodes: int = 0
    policy_every: int = 8


@dataclass(frozen=True)
class TrainSection:
    lr: float = 1e-4
    batch_size: int = 128
    weight_reg: float = 1e-4
    passes: int = 2
    loss: str = "l2"
    pairwise_weight: float = 1.0  # the weight of the ranking term, pairwise or listwise
    mirror: bool = True
    precision: str = "auto"
    ema: float = 0.0  # per-batch decay of the weights' moving average (0: none); it is what is evaluated and kept


@dataclass(frozen=True)
class DevelopmentSection:
    styles: tuple = TRAINING_STYLES
    layouts_per_style: int = 1
    steps: int = 60
    every_rounds: int = 4


@dataclass(frozen=True)
class SelectionSection:
    metric: str = "within_step_spearman"


@dataclass(frozen=True)
class CampaignConfig:
    """A campaign file: ``[campaign]`` seed and init checkpoint plus one section per dataclass."""

    seed: int = 0
    init: str | None = None
    cities: CitiesSection = field(default_factory=CitiesSection)
    datagen: DatagenSection = field(default_factory=DatagenSection)
    train: TrainSection = field(default_factory=TrainSection)
    development: DevelopmentSection = field(default_factory=DevelopmentSection)
    selection: SelectionSection = field(default_factory=SelectionSection)

    def __post_init__(self):
        check_int(self.seed, "campaign: seed", 0, MAX_SEED)
        c, d, t, v = self.cities, self.datagen, self.train, self.development
        for style in (*c.styles, *v.styles):
            if style not in STYLES:
                raise L2SError(f"campaign: style {style!r} is not one of {', '.join(STYLES)}")
        for name in c.fixed:
            if name in EVALUATION_SCENES:
                raise L2SError(f"campaign: cities.fixed {name!r} is an evaluation scene; evaluation scenes "
                               f"({', '.join(EVALUATION_SCENES)}) never enter training")
            if name not in (*PROCEDURAL_NAMES, *OSM_SCENES):
                raise L2SError(f"campaign: cities.fixed {name!r} is not a catalogue scene")
        if not c.styles and not c.fixed:
            raise L2SError("campaign: no training city (cities.styles and cities.fixed are empty)")
        check_float(c.size, "campaign: cities.size", 20.0, 2000.0)
        check_int(c.episodes_per_layout, "campaign: cities.episodes_per_layout", 1, 10_000)
        check_int(d.steps, "campaign: datagen.steps", 1, MAX_STEPS)
        check_int(d.width, "campaign: datagen.width", 1, MAX_IMAGE_SIDE)
        check_int(d.height, "campaign: datagen.height", 1, MAX_IMAGE_SIDE)
        check_float(d.hfov, "campaign: datagen.hfov", 0.0, 180.0, open_low=True)
        check_int(d.episodes_per_round, "campaign: datagen.episodes_per_round", 1, 10_000)
        check_int(d.on_policy_episodes, "campaign: datagen.on_policy_episodes", 0, d.episodes_per_round)
        check_int(d.policy_every, "campaign: datagen.policy_every", 1, 1_000_000)
        if d.on_policy_episodes and not self.init:
            raise L2SError("campaign: datagen.on_policy_episodes needs campaign.init (the first policy round's policy)")
        check_float(t.lr, "campaign: train.lr", 0.0, 1.0, open_low=True)
        check_int(t.batch_size, "campaign: train.batch_size", 2, 65_536)
        check_float(t.weight_reg, "campaign: train.weight_reg", 0.0)
        check_int(t.passes, "campaign: train.passes", 1, 1000)
        check_float(t.pairwise_weight, "campaign: train.pairwise_weight", 0.0)
        if check_float(t.ema, "campaign: train.ema", 0.0, 1.0) == 1.0:
            raise L2SError("campaign: train.ema must be below 1 (1 would never move the average)")
        for key, value, known in (("train.loss", t.loss, LOSSES), ("train.precision", t.precision, PRECISIONS),
                                  ("selection.metric", self.selection.metric, SELECTION_METRICS)):
            if value not in known:
                raise L2SError(f"campaign: {key} {value!r} is not one of {', '.join(known)}")
        if not isinstance(t.mirror, bool):
            raise L2SError(f"campaign: train.mirror must be true or false, got {t.mirror!r}")
        check_int(v.layouts_per_style, "campaign: development.layouts_per_style", 0, 100)
        check_int(v.steps, "campaign: development.steps", 1, MAX_STEPS)
        check_int(v.every_rounds, "campaign: development.every_rounds", 1, 1_000_000)
        if not v.styles or not v.layouts_per_style:
            raise L2SError("campaign: the development set is empty (development.styles / layouts_per_style)")

    @classmethod
    def from_toml(cls, path) -> "CampaignConfig":
        """Read a campaign file; unknown sections or keys are one L2SError line."""
        path = Path(path)
        return cls.from_dict(read_toml(path, f"campaign {path}", "a campaign file is TOML, see campaigns/scorenet.toml"),
                             path)

    @classmethod
    def from_dict(cls, raw: dict, path) -> "CampaignConfig":
        """The settings of a campaign file's tables (as ``from_toml`` reads them, or a ledger phase's
        ``config`` with its top-level seed and init); ``path`` names them in error lines."""
        if "campaign" not in raw and "seed" in raw:
            raw = {"campaign": {key: raw[key] for key in ("seed", "init") if raw.get(key) is not None},
                   **{key: value for key, value in raw.items() if key not in ("seed", "init")}}
        sections = {f.name: f.default_factory for f in fields(cls) if f.name not in ("seed", "init")}
        unknown = sorted(set(raw) - {"campaign", *sections})
        if unknown:
            raise L2SError(f"campaign {path}: unknown section [{unknown[0]}] (known: campaign, {', '.join(sections)})")
        top = raw.get("campaign", {})
        extra = sorted(set(top) - {"seed", "init"})
        if extra:
            raise L2SError(f"campaign {path}: unknown key campaign.{extra[0]} (known: seed, init)")
        values = dict(top)
        for name, section in sections.items():
            known = {f.name for f in fields(section)}
            given = raw.get(name, {})
            if not isinstance(given, dict):
                raise L2SError(f"campaign {path}: [{name}] must be a table")
            bad = sorted(set(given) - known)
            if bad:
                raise L2SError(f"campaign {path}: unknown key {name}.{bad[0]} (known: {', '.join(sorted(known))})")
            values[name] = section(**{k: tuple(v) if isinstance(v, list) else v for k, v in given.items()})
        return cls(**values)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    @property
    def camera(self) -> CameraSpec:
        return CameraSpec(self.datagen.width, self.datagen.height, self.datagen.hfov)


def episode_plan(config: CampaignConfig, episode: int) -> dict:
    """City, episode seed and policy slot of global training episode ``episode`` (pure function)."""
    layout = episode // config.cities.episodes_per_layout
    pool = [*config.cities.styles, *config.cities.fixed]
    kind = pool[layout % len(pool)]
    if kind in config.cities.styles:
        seed = city_seed(config.seed, kind, layout // len(pool))
        city = {"name": f"{kind}_s{seed}", "style": kind, "seed": seed}
    else:
        city = {"name": kind}
    per_round = config.datagen.episodes_per_round
    return {"episode": int(episode), "city": city, "seed_base": config.seed, "seed": episode_seed(config.seed, episode),
            "round": episode // per_round, "on_policy": episode % per_round < config.datagen.on_policy_episodes}


def development_plan(config: CampaignConfig) -> list[dict]:
    """The development episodes: one per new layout of a seed stream apart from training's."""
    plans = []
    for style in config.development.styles:
        for index in range(config.development.layouts_per_style):
            seed = city_seed(config.seed ^ DEV_SALT, style, index)
            number = DEV_EPISODE_BASE + len(plans)
            plans.append({"episode": number, "city": {"name": f"dev_{style}_s{seed}", "style": style, "seed": seed},
                          "seed_base": config.seed ^ DEV_SALT, "seed": episode_seed(config.seed ^ DEV_SALT, number),
                          "round": -1, "on_policy": False})
    return plans


def campaign_episode(plan: dict, settings: dict, scenes_dir: str, policy: str | None):
    """Worker: build the plan's city when new (under a lock), run its datagen episode, return its samples."""
    scenes = Path(scenes_dir)
    scenes.mkdir(parents=True, exist_ok=True)
    with open(scenes / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        folder = build_city(plan["city"], settings["size"], scenes)
    on_policy = plan["on_policy"] and policy is not None
    datagen = DatagenConfig(scene=str(folder) if "style" in plan["city"] else plan["city"]["name"], samples=1,
                            steps=settings["steps"], seed=plan["seed_base"], camera=CameraSpec(**settings["camera"]),
                            policy="learned" if on_policy else "oracle", checkpoint=policy if on_policy else None)
    return generate_episode(datagen, plan["episode"])


def parse_budget(text: str) -> float:
    """Seconds of a budget such as ``2h``, ``90m``, ``600s`` or ``600``."""
    units = {"h": 3600.0, "m": 60.0, "s": 1.0}
    value, unit = (text[:-1], units[text[-1]]) if text and text[-1] in units else (text, 1.0)
    try:
        seconds = float(value) * unit
    except ValueError:
        raise L2SError(f"learn: --budget {text!r}: not a duration (e.g. 2h, 90m, 600s)") from None
    return check_float(seconds, "learn: --budget (seconds)", 0.0, 30 * 86400.0, open_low=True)


def machine() -> dict:
    """The CPU, core count and torch version a slice ran on."""
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "gpu": gpu, "torch": torch.__version__}


def read_ledger(path: Path, label: str) -> dict:
    """A ledger file's data, refused in one line when unreadable, not a ledger or of another code version."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise L2SError(f"{label}: ledger {path}: unreadable ({type(error).__name__}); restore it from git") from None
    if not isinstance(data, dict) or data.get("format") != LEDGER_FORMAT:
        raise L2SError(f"{label}: ledger {path}: not a campaign ledger")
    if data.get("campaign_version") != CAMPAIGN_VERSION:
        raise L2SError(f"{label}: ledger {path}: written by campaign code version {data.get('campaign_version')}, "
                       f"this code is version {CAMPAIGN_VERSION}; continue it with that code or start a new state")
    return data


class Ledger:
    """What a campaign has consumed: its rounds (episodes, cities, seeds, samples) and slices."""

    def __init__(self, data: dict):
        self.data = data

    @classmethod
    def new(cls, config: CampaignConfig, init_sha256: str | None) -> "Ledger":
        return cls({"format": LEDGER_FORMAT, "campaign_version": CAMPAIGN_VERSION, "config": config.to_dict(),
                    "config_digest": config.digest(), "init_sha256": init_sha256, "rounds": [], "slices": [],
                    "files": {}, "best": None, "policy_round": 0,
                    "phases": [{"first_round": 0, "config": config.to_dict(), "config_digest": config.digest()}]})

    @classmethod
    def load(cls, state: Path, config: CampaignConfig, new_phase: bool = False) -> "Ledger":
        """The ledger of ``state``, checked against the campaign file and the state's files. With
        ``new_phase`` the file's changed settings start a new phase (same seed and init: the same
        campaign); the ledger keeps every phase's settings and first round."""
        path = state / LEDGER
        data = read_ledger(path, "learn")
        for name, digest in data.get("files", {}).items():
            if not (state / name).is_file() or file_sha256(state / name) != digest:
                raise L2SError(f"learn: {state / name} does not match the ledger (missing or changed since the "
                               "ledger was written); restore the state folder from git")
        data.setdefault("phases", [{"first_round": 0, "config": data["config"], "config_digest": data["config_digest"]}])
        same = data["config_digest"] == config.digest()
        if same and new_phase:
            raise L2SError(f"learn: --new-phase: the campaign file's settings are those of {path}'s current phase")
        if not same and not new_phase:
            raise L2SError(f"learn: ledger {path}: made with other campaign settings (they are in the ledger's "
                           "'config'); use the same file, a new --state, or --new-phase to continue this state "
                           "under the file's settings")
        if not same:
            for key in ("seed", "init"):
                if data["config"][key] != getattr(config, key):
                    raise L2SError(f"learn: --new-phase: campaign.{key} {getattr(config, key)!r} differs from the "
                                   f"state's {data['config'][key]!r}; a new phase keeps the campaign's seed and init")
            data["phases"].append({"first_round": len(data["rounds"]), "config": config.to_dict(),
                                   "config_digest": config.digest()})
            data["config"], data["config_digest"] = config.to_dict(), config.digest()
        return cls(data)

    @property
    def phase(self) -> int:
        """The index of the current phase (0 for a campaign whose settings never changed)."""
        return len(self.data["phases"]) - 1

    @property
    def rounds(self) -> int:
        return len(self.data["rounds"])

    def samples(self) -> int:
        return sum(episode["samples"] for row in self.data["rounds"] for episode in row["episodes"])

    def seeds(self) -> list[int]:
        return [episode["seed"] for row in self.data["rounds"] for episode in row["episodes"]]


@dataclass
class Trainer:
    """The model, its optimiser and normalisation, trained one round at a time; with ``train.ema``
    also the moving average of its weights (``average``), which is what is evaluated and kept."""

    config: CampaignConfig
    model: object
    optimiser: object
    meta: object
    device: str
    autocast: bool
    average: object = None

    @property
    def evaluated(self):
        """The network the development set, ``best.pt`` and ``policy.pt`` see."""
        return self.model if self.average is None else self.average

    def _update_average(self) -> None:
        decay = self.config.train.ema
        with torch.no_grad():
            for kept, current in zip(self.average.state_dict().values(), self.model.state_dict().values()):
                if kept.dtype.is_floating_point:
                    kept.mul_(decay).add_(current, alpha=1.0 - decay)
                else:
                    kept.copy_(current)

    def train_round(self, round_index: int, samples: list) -> dict:
        """``passes`` passes over one round's samples, whole steps per batch; returns the mean losses."""
        train = self.config.train
        inputs, targets, groups = _stack(samples)
        rng = np.random.default_rng([self.config.seed, round_index, 0x5452])
        torch.manual_seed(int(rng.integers(2**62)))
        self.model.train()
        term = "listwise" if train.loss.endswith("listwise") else "pairwise"
        ranking_loss = listwise_loss if term == "listwise" else pairwise_loss
        totals = {"loss": 0.0, "mse": 0.0, term: 0.0}
        batches = 0
        normalised = self.meta.normalise(targets).astype(np.float32)
        for _ in range(train.passes):
            for batch in _group_batches(groups, train.batch_size, rng):
                x = inputs[batch]
                if train.mirror:
                    x = mirror_inputs(x, rng.random(len(batch)) < 0.5)
                x = torch.from_numpy(x.astype(np.float32)).to(self.device)
                y = torch.from_numpy(normalised[batch]).to(self.device)
                g = torch.from_numpy(groups[batch]).to(self.device)
                with torch.autocast(torch.device(self.device).type, dtype=torch.bfloat16, enabled=self.autocast):
                    prediction = self.model(x)
                prediction = prediction.float()
                mse = torch.mean((prediction - y) ** 2)
                ranking = ranking_loss(prediction, y, g) if train.loss != "l2" else prediction.sum() * 0.0
                loss = (mse if train.loss.startswith("l2") else 0.0) + train.pairwise_weight * ranking \
                    + train.weight_reg * weight_penalty(self.model)
                self.optimiser.zero_grad(set_to_none=True)
                loss.backward()
                self.optimiser.step()
                if self.average is not None:
                    self._update_average()
                totals["loss"] += float(loss.detach())
                totals["mse"] += float(mse.detach())
                totals[term] += float(ranking.detach())
                batches += 1
        return {key: value / max(batches, 1) for key, value in totals.items()} | {"batches": batches}

    def predict(self, inputs: np.ndarray) -> np.ndarray:
        """Scores of the evaluated network in oracle units (eval mode, BatchNorm folded)."""
        return predict_scores(self.evaluated, self.meta, inputs, self.device, self.autocast)


def predict_scores(model, meta, inputs: np.ndarray, device: str = "cpu", autocast: bool = False) -> np.ndarray:
    """A ScoreNet's scores of ``inputs`` [N, C, D, H, W] in oracle units (eval mode, BatchNorm folded)."""
    folded = model.folded()
    out = []
    with torch.no_grad():
        for start in range(0, len(inputs), 512):
            x = torch.from_numpy(inputs[start:start + 512].astype(np.float32)).to(device)
            with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=autocast):
                out.append(folded(x).float().cpu().numpy().astype(np.float64))
    return meta.denormalise(np.concatenate(out)) if out else np.zeros(0)


def _stack(samples: list):
    """Inputs, targets and step-group ids of a list of ``EpisodeSamples``."""
    inputs = np.concatenate([s.inputs for s in samples])
    targets = np.concatenate([s.targets for s in samples]).astype(np.float64)
    scene = np.concatenate([np.full(len(s), s.scene) for s in samples])
    episode = np.concatenate([np.full(len(s), s.episode, dtype=np.int64) for s in samples])
    step = np.concatenate([s.step for s in samples])
    return inputs, targets, step_groups(scene, episode, step)


def _group_batches(groups: np.ndarray, batch_size: int, rng) -> list[np.ndarray]:
    """Sample indices in batches of whole step groups (shuffled groups, about ``batch_size`` each)."""
    order = np.argsort(groups, kind="stable")
    members = np.split(order, np.flatnonzero(np.diff(groups[order])) + 1)
    batches, current, size = [], [], 0
    for index in rng.permutation(len(members)):
        current.append(members[index])
        size += len(members[index])
        if size >= batch_size:
            batches.append(np.concatenate(current))
            current, size = [], 0
    if size >= 2:
        batches.append(np.concatenate(current))
    return batches


def development_metrics(predict, development: list) -> dict:
    """Global and within-step metrics of ``predict`` (inputs -> oracle-unit scores) on the development
    episodes, pooled and per city."""
    rows = {}
    by_city: dict[str, list] = {}
    for samples in development:
        by_city.setdefault(samples.scene, []).append(samples)
    for name, items in [("all", development), *sorted(by_city.items())]:
        inputs, targets, groups = _stack(items)
        prediction = predict(inputs)
        constant = np.ptp(targets) == 0
        rows[name] = {"samples": int(len(targets)),
                      "spearman": None if constant else float(spearmanr(prediction, targets).statistic),
                      **within_step_metrics(prediction, targets, groups)}
    return rows


def selection_value(metrics: dict, metric: str) -> float:
    """The campaign file's selection metric on the pooled development set, larger is better."""
    pooled = metrics["all"]
    if metric == "mean_spearman":
        parts = (pooled["spearman"], pooled["within_step_spearman"])
        value = None if None in parts else sum(parts) / 2
    else:
        value = pooled[metric]
    if value is None:
        return -math.inf
    return -value if metric == "top1_regret" else value


@dataclass
class SliceResult:
    state: Path
    rounds: int
    new_rounds: int
    samples: int
    new_samples: int
    seconds: float
    development: dict | None
    best: dict | None


def default_folders(config_path: Path, state=None, work=None) -> tuple[Path, Path]:
    """The state folder (the campaign file's path without .toml) and work folder (build/campaigns/NAME)."""
    state = Path(state) if state else Path(config_path).with_suffix("")
    return state, Path(work) if work else Path("build") / "campaigns" / state.name


def run_slice(config_path, state=None, work=None, budget: float = 7200.0, max_rounds: int | None = None,
              workers: int = 1, ray_address: str | None = None, threads: int | None = None, device: str = "cpu",
              progress: bool = True, new_phase: bool = False, config: CampaignConfig | None = None) -> SliceResult:
    """One slice of the campaign in ``config_path``: resume its state, run rounds within ``budget``
    seconds (at most ``max_rounds``), leave the state ready to commit. ``new_phase`` continues the
    state under the file's changed settings; ``config`` stands for the file's settings (a replay)."""
    config_path = Path(config_path)
    config = config or CampaignConfig.from_toml(config_path)
    state, work = default_folders(config_path, state, work)
    if threads:
        torch.set_num_threads(threads)
    started = time.perf_counter()
    ledger, trainer = _open_state(config, config_path, state, device, new_phase)
    start_rounds, start_samples = ledger.rounds, ledger.samples()
    initial_policy = str(resolve_init(config.init, config_path)) if config.init else None
    development = development_set(config, work, workers, ray_address, progress)
    if ledger.data["best"] and ledger.data["best"].get("phase", 0) != ledger.phase:
        _rescore_best(ledger, state, config, development, device, trainer.autocast)
    slice_row = {"slice": len(ledger.data["slices"]), "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                 "code_version": code_version(), **machine(), "threads": torch.get_num_threads(),
                 "workers": workers, "ray": bool(ray_address), "device": device,
                 "first_round": start_rounds}
    metrics = None

    runner = Executor(campaign_episode, workers, ray_address, label="learn", always_pool=True,
                      settings=_episode_settings(config), scenes_dir=str(work / "scenes"))
    bar = tqdm(total=max_rounds, desc="learn", unit="round", disable=not progress, dynamic_ncols=True)
    submitted: dict[int, list] = {}
    results: dict[int, object] = {}
    round_seconds: list[float] = []
    try:
        while max_rounds is None or ledger.rounds - start_rounds < max_rounds:
            elapsed = time.perf_counter() - started
            expected = float(np.median(round_seconds)) if round_seconds else 0.0
            if elapsed + expected > budget:
                break
            r = ledger.rounds
            round_started = time.perf_counter()
            for ahead in (r, r + 1):
                if ahead not in submitted and _policy_ready(config, ledger, ahead):
                    submitted[ahead] = _submit_round(config, runner, ahead, state, initial_policy)
            samples = _collect(runner, submitted.pop(r), results)
            if r == 0 and not config.init:
                _set_normalisation(trainer.meta, samples)
            losses = trainer.train_round(r, samples)
            row = {"round": r, "slice": slice_row["slice"], "policy_round": r // config.datagen.policy_every,
                   "episodes": [{"episode": s.episode, "city": plan["city"], "seed": plan["seed"],
                                 "on_policy": plan["on_policy"], "samples": len(s)}
                                for s, plan in ((s, episode_plan(config, s.episode)) for s in samples)],
                   "losses": losses}
            ledger.data["rounds"].append(row)
            round_seconds.append(time.perf_counter() - round_started)
            if (r + 1) % config.datagen.policy_every == 0 and config.datagen.on_policy_episodes:
                _save_checkpoint(state / POLICY, trainer)
                ledger.data["policy_round"] = (r + 1) // config.datagen.policy_every
            line = {"round": r, "samples": sum(len(s) for s in samples), **losses}
            if (r + 1) % config.development.every_rounds == 0:
                metrics = development_metrics(trainer.predict, development)
                line["development"] = metrics
                value = selection_value(metrics, config.selection.metric)
                best = ledger.data["best"]
                if best is None or value > best["value"]:
                    _save_checkpoint(state / BEST, trainer)
                    ledger.data["best"] = {"round": r, "metric": config.selection.metric, "value": value,
                                           "development": metrics["all"], "phase": ledger.phase}
                if progress:
                    pooled = metrics["all"]
                    tqdm.write(f"learn: round {r} ({ledger.samples()} samples): development rho "
                               f"{_shown(pooled['spearman'])}, within-step rho {_shown(pooled['within_step_spearman'])}, "
                               f"top-1 regret {_shown(pooled['top1_regret'])}"
                               f"{' (best)' if ledger.data['best']['round'] == r else ''}", file=sys.stderr)
            _append_metrics(state / METRICS, line)
            slice_row |= {"rounds": ledger.rounds - start_rounds, "seconds": round(time.perf_counter() - started, 1),
                          "samples": ledger.samples() - start_samples}
            _save_state(state, ledger, trainer, slice_row)
            atomic_write_text(state / README, campaign_readme(config_path, state, ledger))
            bar.update(1)
            bar.set_postfix(samples=ledger.samples(), loss=f"{losses['loss']:.4f}")
    finally:
        bar.close()
        runner.close()
    if ledger.rounds == start_rounds:
        raise L2SError(f"learn: the budget of {budget:.0f} s ended before one round finished; give a larger --budget")
    return SliceResult(state, ledger.rounds, ledger.rounds - start_rounds, ledger.samples(),
                       ledger.samples() - start_samples, time.perf_counter() - started, metrics, ledger.data["best"])


def _rescore_best(ledger: Ledger, state: Path, config: CampaignConfig, development: list, device: str,
                  autocast: bool) -> None:
    """A new phase may bring another development set or rule: the kept ``best.pt`` is scored by them
    before any new checkpoint is compared with it."""
    model, meta = load_checkpoint(state / BEST, device=device)
    metrics = development_metrics(lambda inputs: predict_scores(model, meta, inputs, device, autocast), development)
    ledger.data["best"] |= {"metric": config.selection.metric, "value": selection_value(metrics, config.selection.metric),
                            "development": metrics["all"], "phase": ledger.phase}


def replay(config_path, source: Path, state, work=None, workers: int = 1, ray_address: str | None = None,
           threads: int | None = None, device: str = "cpu", progress: bool = True) -> SliceResult:
    """Replay the lineage of the ledger ``source`` into the new state folder ``state``: each of its
    phases with that phase's settings for that phase's rounds, in one go."""
    source = Path(source)
    data = read_ledger(source, "learn --replay")
    if Path(state).exists() and any(Path(state).iterdir()):
        raise L2SError(f"learn --replay: --state {state} is not empty; a replay starts a new state folder")
    phases = data.get("phases") or [{"first_round": 0, "config": data["config"]}]
    ends = [phase["first_round"] for phase in phases[1:]] + [len(data["rounds"])]
    result, previous = None, None
    for phase, end in zip(phases, ends):
        rounds = end - phase["first_round"]
        if rounds <= 0:
            continue
        config = CampaignConfig.from_dict(phase["config"], source)
        result = run_slice(config_path, state, work, math.inf, rounds, workers, ray_address, threads, device, progress,
                           new_phase=previous is not None and config.digest() != previous, config=config)
        previous = config.digest()
    if result is None:
        raise L2SError(f"learn --replay: {source} records no rounds")
    return result


def _set_normalisation(meta, samples: list) -> None:
    """A campaign from scratch normalises targets by its first round's mean and deviation."""
    targets = np.concatenate([s.targets for s in samples]).astype(np.float64)
    meta.target_mean = float(targets.mean())
    meta.target_std = float(targets.std()) if targets.std() > 1e-12 else 1.0


def _shown(value) -> str:
    return "undefined" if value is None else f"{value:.4f}"


def _policy_ready(config: CampaignConfig, ledger: Ledger, round_index: int) -> bool:
    """Round ``round_index`` may be generated now: no on-policy episodes, or its policy is saved."""
    if not config.datagen.on_policy_episodes:
        return True
    return round_index // config.datagen.policy_every <= ledger.data["policy_round"]


def _submit_round(config: CampaignConfig, runner, round_index: int, state: Path, initial_policy: str | None) -> list[int]:
    per_round = config.datagen.episodes_per_round
    policy = None
    if config.datagen.on_policy_episodes:
        policy = str(state / POLICY) if (state / POLICY).is_file() else initial_policy
    episodes = list(range(round_index * per_round, (round_index + 1) * per_round))
    for episode in episodes:
        runner.submit(episode_plan(config, episode), policy=policy)
    return episodes


def _collect(runner, episodes: list[int], results: dict) -> list:
    """The samples of ``episodes`` in episode order (results of later rounds are kept for them)."""
    while any(e not in results for e in episodes):
        samples = runner.next_result()
        results[int(samples.episode)] = samples
    return [results.pop(e) for e in episodes]


def _episode_settings(config: CampaignConfig) -> dict:
    """What every campaign episode shares: layout size, steps and camera."""
    return {"size": config.cities.size, "steps": config.datagen.steps, "camera": asdict(config.camera)}


def development_cache(config: CampaignConfig, work: Path) -> Path:
    """The development set's samples in ``work``, named by what decides them alone (its episodes' plans,
    steps, layout size and camera): campaigns that differ elsewhere share it."""
    decided_by = {"plans": development_plan(config), **_episode_settings(config), "steps": config.development.steps}
    digest = hashlib.sha256(json.dumps(decided_by, sort_keys=True).encode()).hexdigest()
    return Path(work) / f"development-{digest[:16]}.npz"


def development_set(config: CampaignConfig, work: Path, workers: int = 1, ray_address=None, progress=True) -> list:
    """The development episodes' samples: read from the work folder, or generated there (once a machine)."""
    plans = development_plan(config)
    cache = development_cache(config, work)
    if cache.is_file():
        with np.load(cache) as data:
            return [EpisodeSamples(str(data[f"scene{i}"]), int(data[f"episode{i}"]), data[f"inputs{i}"],
                                   data[f"targets{i}"], data[f"step{i}"], data[f"pose{i}"], data[f"obs_surf{i}"])
                    for i in range(len(plans))]
    if progress:
        print(f"learn: generating the development set ({len(plans)} episodes of {config.development.steps} steps)",
              file=sys.stderr)
    dev_settings = {**_episode_settings(config), "steps": config.development.steps}
    with Executor(campaign_episode, workers, ray_address, label="learn: development", always_pool=True,
                  settings=dev_settings, scenes_dir=str(work / "scenes")) as runner:
        for plan in plans:
            runner.submit(plan, policy=None)
        found = {}
        while runner.busy():
            samples = runner.next_result()
            found[int(samples.episode)] = samples
    development = [found[plan["episode"]] for plan in plans]
    arrays = {f"{name}{i}": getattr(samples, name) for i, samples in enumerate(development)
              for name in ("scene", "episode", "inputs", "targets", "step", "pose", "obs_surf")}
    cache.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(cache, buffer.getvalue())
    return development


def _save_checkpoint(path: Path, trainer: Trainer) -> None:
    """The evaluated network (the moving average when there is one) as a checkpoint."""
    save_checkpoint(path, trainer.evaluated, trainer.meta)


def _append_metrics(path: Path, line: dict) -> None:
    """Rewritten whole and atomically (a few tens of kB): a killed slice never leaves half a line."""
    previous = path.read_text() if path.is_file() else ""
    atomic_write_text(path, previous + json.dumps(line, sort_keys=True) + "\n")


def _save_state(state: Path, ledger: Ledger, trainer: Trainer, slice_row: dict) -> None:
    """Write model, optimiser and ledger (with the digests of every state file), atomically each."""
    save_checkpoint(state / MODEL, trainer.model, trainer.meta)
    if trainer.average is not None:
        save_checkpoint(state / AVERAGE, trainer.average, trainer.meta)
    buffer = io.BytesIO()
    torch.save({"format": OPTIMISER_FORMAT, "optimiser": trainer.optimiser.state_dict()}, buffer)
    atomic_write_bytes(state / OPTIMISER, buffer.getvalue())
    slices = ledger.data["slices"]
    if slices and slices[-1]["slice"] == slice_row["slice"]:
        slices[-1] = dict(slice_row)
    else:
        slices.append(dict(slice_row))
    names = [MODEL, OPTIMISER, *(name for name in (AVERAGE, BEST, POLICY, METRICS) if (state / name).is_file())]
    ledger.data["files"] = {name: file_sha256(state / name) for name in names}
    atomic_write_text(state / LEDGER, json.dumps(ledger.data, indent=1, sort_keys=True) + "\n")


def _moving_average(config: CampaignConfig, model, saved: Path | None, device: str):
    """The weights' moving average: resumed from ``saved``, else started at ``model``'s weights; None
    without ``train.ema``."""
    if not config.train.ema:
        return None
    if saved is not None and saved.is_file():
        return load_checkpoint(saved, device=device)[0]
    return copy.deepcopy(model)


def _open_state(config: CampaignConfig, config_path: Path, state: Path, device: str, new_phase: bool = False):
    """The ledger and trainer of ``state``: resumed when it holds a ledger (a new phase with
    ``new_phase``), else started from the init. The file's learning rate holds from here on."""
    autocast = resolve_inference_dtype(config.train.precision, device) == BFLOAT16
    layout = _input_layout()
    if (state / LEDGER).is_file():
        ledger = Ledger.load(state, config, new_phase)
        model, meta = load_checkpoint(state / MODEL, device=device)
        optimiser = torch.optim.Adam(model.parameters(), lr=config.train.lr)
        payload = load_tagged(state / OPTIMISER, OPTIMISER_FORMAT, f"learn: {state / OPTIMISER}",
                              "a campaign optimiser state")
        optimiser.load_state_dict(payload["optimiser"])
        for group in optimiser.param_groups:
            group["lr"] = config.train.lr
        averaged_before = ledger.data["phases"][-2 if new_phase else -1]["config"]["train"].get("ema", 0.0) > 0
        return ledger, Trainer(config, model, optimiser, meta, device, autocast,
                               _moving_average(config, model, state / AVERAGE if averaged_before else None, device))
    if new_phase:
        raise L2SError(f"learn: --new-phase: {state} holds no campaign state to continue")
    if state.exists() and any(state.iterdir()):
        raise L2SError(f"learn: state folder {state} holds files but no {LEDGER}; give an empty or new --state")
    if config.init:
        init = resolve_init(config.init, config_path)
        model, meta = load_checkpoint(init, device=device)
        check_input_layout(meta, layout)
        meta.extra = {"init_checkpoint": {"path": str(config.init), "sha256": file_sha256(init)}}
        init_sha = file_sha256(init)
    else:
        torch.manual_seed(config.seed)
        model = ScoreNet(NetConfig()).to(device)
        meta = CheckpointMeta(net=NetConfig(), input_layout=layout, code_version=code_version())
        init_sha = None
    meta.extra["campaign"] = {"config_digest": config.digest()}
    optimiser = torch.optim.Adam(model.parameters(), lr=config.train.lr)
    state.mkdir(parents=True, exist_ok=True)
    return Ledger.new(config, init_sha), Trainer(config, model, optimiser, meta, device, autocast,
                                                 _moving_average(config, model, None, device))


def _input_layout() -> dict:
    """The input layout of the samples datagen makes on the catalogue's voxel size."""
    return map_configuration(VOXEL_SIZE, DEFAULT_RAY_BIN_DEG, resolve_ray_bin_statistic(None))["input_layout"]


def resolve_init(init: str, config_path: Path) -> Path:
    """The init checkpoint: a path relative to the campaign file, the working folder, or a shipped name."""
    found = find_checkpoint(init, config_path.parent)
    if found is None:
        raise L2SError(f"campaign {config_path}: init checkpoint {init!r} not found")
    return found


def _consumed(ledger: Ledger) -> str:
    data = ledger.data
    episodes = [e for row in data["rounds"] for e in row["episodes"]]
    cities = {e["city"]["name"] for e in episodes}
    return (f"- Rounds: {ledger.rounds}, fresh samples consumed: {ledger.samples()}, episodes: {len(episodes)} "
            f"({sum(e['on_policy'] for e in episodes)} on-policy), cities: {len(cities)}")


def _slice_lines(ledger: Ledger, config_path: Path, state: Path) -> list[str]:
    """The slices table and the commands that continue and replay the lineage."""
    lines = ["## Slices", "", "| slice | started (UTC) | rounds | samples | seconds | CPU | threads | workers | code |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row in ledger.data["slices"]:
        lines.append(f"| {row['slice']} | {row['started_utc']} | {row.get('rounds', 0)} | {row.get('samples', 0)} | "
                     f"{row.get('seconds', 0)} | {row['cpu']} ({row['cores']} cores) | {row['threads']} | "
                     f"{row['workers']} | {row['code_version']} |")
    phases = ledger.data["phases"]
    ends = [phase["first_round"] for phase in phases[1:]] + [ledger.rounds]
    lines += ["", "## Phases", "", "| phase | rounds | settings digest | changed settings |", "| --- | --- | --- | --- |"]
    for index, (phase, end) in enumerate(zip(phases, ends)):
        changed = _changed_settings(phases[index - 1]["config"], phase["config"]) if index else "the first"
        lines.append(f"| {index} | {phase['first_round']}-{end - 1} | {phase['config_digest'][:16]} | {changed} |")
    return lines + ["", "## Continue, replay", "", "```bash",
                    f"l2s learn {config_path} --budget 2h          # the next slice, from this state",
                    f"l2s learn {config_path} --budget 2h --new-phase   # after changing the file's settings",
                    f"l2s learn {config_path} --state NEW --replay {Path(state) / LEDGER} "
                    "--workers N   # replay the lineage, every phase",
                    "```", ""]


def _changed_settings(before: dict, after: dict) -> str:
    """``section.key old -> new`` for each setting a phase changed."""
    changes = []
    for section in sorted(set(before) | set(after)):
        old, new = before.get(section), after.get(section)
        if isinstance(old, dict) or isinstance(new, dict):
            old, new = old or {}, new or {}
            changes += [f"{section}.{key} {old.get(key)} -> {new.get(key)}" for key in sorted(set(old) | set(new))
                        if old.get(key) != new.get(key)]
        elif old != new:
            changes.append(f"{section} {old} -> {new}")
    return ", ".join(changes) or "none"


def campaign_readme(config_path: Path, state: Path, ledger: Ledger) -> str:
    """The state folder's README: what was consumed, how to continue and replay, where it ran."""
    data = ledger.data
    lines = [f"# Campaign state of {config_path.name}", "", _consumed(ledger),
             f"- Best development checkpoint (`{BEST}`): "
             + (f"round {data['best']['round']}, {data['best']['metric']} {data['best']['value']:.4f}"
                if data["best"] else "none yet"),
             f"- Campaign code version {CAMPAIGN_VERSION}; settings digest {data['config_digest'][:16]}", ""]
    return "\n".join(lines + _slice_lines(ledger, config_path, state))


def export_best(config_path, out, state=None, force: bool = False) -> tuple[Path, Path]:
    """Write the campaign's best development checkpoint to ``out`` and its README (``NAME.README.md``
    beside it: what it learned from, how it was chosen, where and how long it ran, the commands)."""
    config_path = Path(config_path)
    config = CampaignConfig.from_toml(config_path)
    state, _ = default_folders(config_path, state, None)
    if not (state / LEDGER).is_file():
        raise L2SError(f"learn --export: {state} holds no campaign state ({LEDGER}); run a slice first")
    ledger = Ledger.load(state, config)
    best = ledger.data["best"]
    if best is None:
        raise L2SError(f"learn --export: {state} has no best checkpoint yet (no development evaluation has run)")
    out = Path(out)
    readme = out.with_name(out.stem + ".README.md")
    for path, what in ((out, "learn --export"), (readme, "learn --export: README")):
        output_file(path, what, "learn", force)
    payload = (state / BEST).read_bytes()
    _, meta = load_checkpoint(state / BEST)
    metrics = best["development"]
    lines = [f"# `{out.name}`: the ScoreNet of the campaign `{config_path.name}`", "",
             f"- Network: {meta.net.blocks} blocks of {meta.net.units} units, {meta.net.features} features, hidden "
             f"{list(meta.net.hidden)}; SHA-256 {hashlib.sha256(payload).hexdigest()}",
             f"- Started from `{config.init or 'random weights'}` (SHA-256 {ledger.data.get('init_sha256') or '-'}); "
             f"fine-tuned on fresh oracle samples only, each used once", _consumed(ledger),
             f"- Chosen by the campaign file's rule, written before it ran: the highest {best['metric']} on the "
             f"development layouts (new layouts of the styles {', '.join(config.development.styles)}, never a "
             f"training city, never an evaluation scene); round {best['round']}",
             f"- Development layouts at that round: rho {_shown(metrics['spearman'])}, within-step rho "
             f"{_shown(metrics['within_step_spearman'])}, top-1 regret {_shown(metrics['top1_regret'])}",
             f"- Campaign settings digest {ledger.data['config_digest'][:16]}; the ledger `{state / LEDGER}` lists "
             "every episode (city, generator seed, episode seed, policy, samples)", "",
             *_slice_lines(ledger, config_path, state),
             "## Evaluate", "", "```bash",
             f"python eval/campaign_eval.py --checkpoints {out} --campaign {config_path}", "```", ""]
    atomic_write_bytes(out, payload)
    atomic_write_text(readme, "\n".join(lines))
    return out, readme
